"""Camera rays at pixel centres (OpenCV convention, centres at +0.5), in numpy and torch.

K is in the continuous convention: the image spans [0, W] x [0, H] and pixel (u, v) has its centre
at (u + 0.5, v + 0.5). Resizing then scales K and nothing else.

Directions are *not* normalised: they have unit z in the camera frame, so a ray parameter t is
z-depth and `o + t d` with the rendered depth t = D(r) is the back-projected point (paper Sec. III-B,
Semantic-NeRF's `get_rays`). View directions for the colour head are normalised by the adapters.
`pixel_rays` and `frame_rays` are part of the extension API (`semal_plugin.pixel_rays`;
docs/extending.md#the-fieldmodel-contract).
"""

from __future__ import annotations

import numpy as np
import torch


def pixel_rays(K: np.ndarray, c2w: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays through integer pixels (u = column, v = row) of one camera. Returns origins, dirs [N,3]."""
    u = np.asarray(u, dtype=np.float64) + 0.5
    v = np.asarray(v, dtype=np.float64) + 0.5
    cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    dirs = np.einsum("ij,nj->ni", c2w[:3, :3], cam)
    origins = np.broadcast_to(c2w[:3, 3], dirs.shape).copy()
    return origins.astype(np.float32), dirs.astype(np.float32)


def frame_rays(K: np.ndarray, c2w: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays of every pixel of a frame in row-major order, [H*W, 3] each."""
    v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    return pixel_rays(K, c2w, u.ravel(), v.ravel())


def pixel_rays_torch(K: torch.Tensor, c2w: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`pixel_rays` for many cameras at once on any device: K [N,3,3], c2w [N,4,4] per ray, integer
    pixels u, v [N]. Returns origins, dirs [N,3] float32."""
    u = u.to(torch.float32) + 0.5
    v = v.to(torch.float32) + 0.5
    cam = torch.stack([(u - K[:, 0, 2]) / K[:, 0, 0], (v - K[:, 1, 2]) / K[:, 1, 1], torch.ones_like(u)], -1)
    dirs = torch.einsum("rij,rj->ri", c2w[:, :3, :3], cam)
    return c2w[:, :3, 3].contiguous(), dirs


def ray_points(origins: np.ndarray, dirs: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """o + D(r) d: the back-projected points of rays with unit camera-z directions at z-depth D."""
    return origins + depth[:, None] * dirs


def to_tensors(origins: np.ndarray, dirs: np.ndarray, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(origins).to(device), torch.from_numpy(dirs).to(device)
