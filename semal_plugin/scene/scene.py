"""The in-memory scene every part of semal-plugin works on.

Conventions (docs/architecture.md#data-layout; for adapters docs/extending.md#the-fieldmodel-contract): camera-to-world 4x4 poses in the OpenCV convention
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

    def points(self, frames: np.ndarray | None = None, max_points: int = 4_000_000) -> np.ndarray | None:
        """World points back-projected from the sensor depth of `frames` (default: the training
        frames), [P,3] float32, or None without depth (`scene_points`)."""
        return scene_points(self, self.train_ids if frames is None else frames, max_points)

    def bounds(self, frames: np.ndarray | None = None, points: np.ndarray | None = None) -> np.ndarray:
        """[2, 3] float32 world box (min, max) of the scene as the training frames (or `frames`) see
        it: the box of `points` (default: `self.points(frames)`) where there is depth, else the view
        frusta cut at `far` (`scene_bounds`). The box `VolumetricField.create` gives its networks."""
        frames = self.train_ids if frames is None else frames
        return scene_bounds(self, frames, self.points(frames) if points is None else points)

    def class_pixel_shares(self, frames: np.ndarray | None = None) -> np.ndarray:
        """Share of non-void pixels per class over the given frames (all by default)."""
        lab = self.labels if frames is None else self.labels[frames]
        counts = np.bincount(lab[lab >= 0].ravel(), minlength=self.num_classes).astype(np.float64)
        return counts / max(counts.sum(), 1.0)


def scene_points(scene: Scene, frames: np.ndarray, max_points: int = 4_000_000) -> np.ndarray | None:
    """World points back-projected from the sensor depth of `frames` ([P,3] float32), or None.
    A regular pixel stride keeps at most ~max_points points."""
    from ..geometry.rays import pixel_rays, ray_points  # torch stays unimported until asked for

    if scene.depths is None:
        return None
    w, h = scene.image_size
    stride = max(1, int(np.ceil(np.sqrt(len(frames) * w * h / max_points))))
    v, u = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    out = []
    for f in frames:
        z = scene.depths[f][v, u].ravel()
        ok = z > 0
        if not ok.any():
            continue
        o, d = pixel_rays(scene.intrinsics[f], scene.poses[f], u.ravel()[ok], v.ravel()[ok])
        out.append(ray_points(o, d, z[ok]))
    return np.concatenate(out).astype(np.float32) if out else None


def scene_bounds(scene: Scene, frames: np.ndarray, points: np.ndarray | None) -> np.ndarray:
    """[2, 3] world box of the scene: observed points when there is depth, else every frame's view
    frustum cut at `far` (corner rays), which is loose but always contains the visible scene."""
    from ..geometry.rays import pixel_rays

    if points is not None and len(points):
        return np.stack([points.min(0), points.max(0)]).astype(np.float32)
    w, h = scene.image_size
    pts = []
    for f in frames:
        o, d = pixel_rays(scene.intrinsics[f], scene.poses[f], np.array([0, w - 1, 0, w - 1]), np.array([0, 0, h - 1, h - 1]))
        pts += [o, o + d * scene.near, o + d * scene.far]
    pts = np.concatenate(pts)
    return np.stack([pts.min(0), pts.max(0)]).astype(np.float32)
