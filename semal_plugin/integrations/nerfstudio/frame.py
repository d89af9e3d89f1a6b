"""The conventions that the `nerfstudio` adapter and the `semal-data` dataparser share.

Our scenes are OpenCV camera-to-world in the scene's world frame; nerfstudio's cameras are OpenGL
(x right, y up, looking down -z) in a frame where the scene fits its box [-1, 1]^3.
`nerfstudio_frame` gives that frame as nerfstudio's dataparser transform and scale,
p_ns = s (T[:, :3] p + T[:, 3]), recorded in the outputs so that a trained model maps back.

Labels: nerfstudio reads label images as class indices and drops the pixels of `mask_classes` from
every loss. Void and (with --pool-from) unlabelled pixels get one extra class, `UNLABELLED`, listed
in mask_classes; the adapter leaves that class out when it scores such a model.
"""

from __future__ import annotations

import numpy as np
import torch

from ...scene import Scene

CV_TO_GL = np.diag([1.0, -1.0, -1.0])  # flips camera y and z: OpenCV <-> OpenGL camera axes
UNLABELLED = "unlabelled"  # the extra class for void and unlabelled pixels (module docstring)


def nerfstudio_frame(scene: Scene) -> tuple[np.ndarray, float]:
    """(T [3, 4], s): the dataparser transform and scale that centre the scene's box (sensor-depth
    points of the training frames, else their view frusta) at the origin with its longest
    half-extent 1."""
    lo, hi = scene.bounds(scene.train_ids, scene.points(scene.train_ids, max_points=200_000))
    centre = (lo.astype(np.float64) + hi) / 2
    half = max(float((hi - lo).max()) / 2, 1e-6)
    return np.hstack([np.eye(3), -centre[:, None]]), 1.0 / half


def nerfstudio_cameras(scene: Scene, frames: np.ndarray, transform: np.ndarray, scale: float):
    """nerfstudio cameras (OpenGL camera-to-world in the transformed frame) of `frames`; our K has
    pixel centres at +0.5 like nerfstudio's ray generation, so fx, fy, cx, cy carry over."""
    from nerfstudio.cameras.cameras import Cameras, CameraType

    c2w = scene.poses[frames]
    rot = transform[:, :3] @ c2w[:, :3, :3] @ CV_TO_GL
    pos = scale * (c2w[:, :3, 3] @ transform[:, :3].T + transform[:, 3])
    K = scene.intrinsics[frames]
    w, h = scene.image_size
    return Cameras(
        camera_to_worlds=torch.from_numpy(np.concatenate([rot, pos[:, :, None]], 2)).float(),
        fx=torch.from_numpy(K[:, 0, 0:1]).float(),
        fy=torch.from_numpy(K[:, 1, 1:2]).float(),
        cx=torch.from_numpy(K[:, 0, 2:3]).float(),
        cy=torch.from_numpy(K[:, 1, 2:3]).float(),
        width=w,
        height=h,
        camera_type=CameraType.PERSPECTIVE,
    )


def class_colours(num_classes: int) -> torch.Tensor:
    """[C, 3] floats in [0, 1]: the export's palette, for nerfstudio's semantic colour maps."""
    from ...tools.export import class_palette

    return torch.from_numpy(class_palette(num_classes).astype(np.float32) / 255.0)
