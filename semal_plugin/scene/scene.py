"""The in-memory scene every part of semal-plugin works on.

Conventions (README, Data layout): camera-to-world 4x4 poses in the OpenCV convention
(x right, y down, z forward), pixel centres at +0.5, labels 0..C-1 with -1 for void.
Depth is z-depth in metres (0 = no measurement), which is also what the rendered depth of
`semal_plugin.field.sampling` returns, because ray directions have unit camera-z.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

VOID = -1


@dataclass
class Scene:
    name: str
    images: np.ndarray  # [N, H, W, 3] uint8 RGB
    poses: np.ndarray  # [N, 4, 4] float64 camera-to-world, OpenCV convention
    intrinsics: np.ndarray  # [N, 3, 3] float64 pinhole K per frame
    labels: np.ndarray  # [N, H, W] int16, 0..C-1, -1 = void
    class_names: list[str]  # C names (index = class id)
    class_ids: list[int]  # C raw ids of the source dataset, same order
    train_ids: np.ndarray  # indices into the frame axis
    test_ids: np.ndarray
    depths: np.ndarray | None = None  # [N, H, W] float32 metres, 0 = invalid
    near: float = 0.1  # ray bounds along unit-camera-z directions (Semantic-NeRF's Replica: 0.1 / 10)
    far: float = 10.0
    frame_names: list[str] = field(default_factory=list)  # source file stem per frame

    def __post_init__(self) -> None:
        n, h, w = self.labels.shape
        if self.images.shape != (n, h, w, 3):
            raise ValueError(f"images {self.images.shape} do not match labels {self.labels.shape}")
        if self.poses.shape != (n, 4, 4) or self.intrinsics.shape != (n, 3, 3):
            raise ValueError("poses must be [N,4,4] and intrinsics [N,3,3]")
        if self.depths is not None and self.depths.shape != (n, h, w):
            raise ValueError(f"depths {self.depths.shape} do not match labels {self.labels.shape}")
        self.train_ids = np.asarray(self.train_ids, dtype=np.int64)
        self.test_ids = np.asarray(self.test_ids, dtype=np.int64)
        if not self.frame_names:
            self.frame_names = [str(i) for i in range(n)]

    @property
    def num_frames(self) -> int:
        return int(self.labels.shape[0])

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    @property
    def image_size(self) -> tuple[int, int]:
        """(W, H)"""
        return int(self.labels.shape[2]), int(self.labels.shape[1])

    def resized(self, width: int, height: int) -> "Scene":
        """The scene at another working resolution; K scales with it, labels use nearest neighbour."""
        w0, h0 = self.image_size
        if (width, height) == (w0, h0):
            return self
        sx, sy = width / w0, height / h0
        K = self.intrinsics.copy()
        # K is continuous (pixel centres at +0.5, semal_plugin.geometry.rays), so resizing just scales it.
        K[:, 0, :] *= sx
        K[:, 1, :] *= sy
        area = cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR
        images = np.stack([cv2.resize(im, (width, height), interpolation=area) for im in self.images])
        labels = np.stack(
            [cv2.resize(lb, (width, height), interpolation=cv2.INTER_NEAREST) for lb in self.labels]
        )
        depths = None
        if self.depths is not None:
            depths = np.stack(
                [cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST) for d in self.depths]
            )
        return replace(self, images=images, labels=labels, depths=depths, intrinsics=K)

    def downscaled(self, factor: float) -> "Scene":
        w0, h0 = self.image_size
        return self.resized(max(1, round(w0 / factor)), max(1, round(h0 / factor)))

    def class_pixel_shares(self, frames: np.ndarray | None = None) -> np.ndarray:
        """Share of non-void pixels per class over the given frames (all by default)."""
        lab = self.labels if frames is None else self.labels[frames]
        counts = np.bincount(lab[lab >= 0].ravel(), minlength=self.num_classes).astype(np.float64)
        return counts / max(counts.sum(), 1.0)
