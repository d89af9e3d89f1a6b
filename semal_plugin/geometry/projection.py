"""Back-projection of depth maps and projection into other cameras, in torch (ViewAL's matching).

Conventions of semal_plugin.geometry.rays: OpenCV camera-to-world poses, continuous K (pixel u spans
[u, u + 1), its centre at u + 0.5), z-depth. Every function runs on the device of its inputs.
"""

from __future__ import annotations

import numpy as np
import torch


def as_tensor(x, device, dtype=torch.float32) -> torch.Tensor:
    t = x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x))
    return t.to(device=device, dtype=dtype)


def backproject_depth(depth: torch.Tensor, pose: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """World points [..., h*w, 3] of every pixel centre of depth maps [..., h, w] (z-depth)."""
    h, w = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(h, device=depth.device, dtype=depth.dtype),
        torch.arange(w, device=depth.device, dtype=depth.dtype),
        indexing="ij",
    )
    return _backproject_at(u.reshape(-1) + 0.5, v.reshape(-1) + 0.5, depth.reshape(*depth.shape[:-2], -1), pose, K)


def _backproject_at(x, y, z, pose, K) -> torch.Tensor:
    """World points of continuous image coordinates (x, y) at z-depth z; leading dims broadcast."""
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    cam = torch.stack([(x - cx) / fx * z, (y - cy) / fy * z, z], -1)
    return cam @ pose[..., :3, :3].transpose(-1, -2) + pose[..., None, :3, 3]


def _camera(points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """World points [..., m, 3] in the camera frame of camera-to-world `pose` [..., 4, 4]."""
    return (points - pose[..., None, :3, 3]) @ pose[..., :3, :3]


def project(points: torch.Tensor, pose: torch.Tensor, K: torch.Tensor):
    """Pixel indices (col, row), as floats, and camera z of world points [..., m, 3] in camera
    (pose, K). The index is the floor of the continuous coordinate (pixel u spans [u, u + 1)).
    Points with z <= 0 get meaningless indices: mask them by z."""
    cam = _camera(points, pose)
    return _pixel_of(cam, K)


def _pixel_of(cam: torch.Tensor, K: torch.Tensor):
    z = cam[..., 2]
    zs = torch.where(z > 0, z, torch.ones_like(z))
    x = K[..., 0, 0, None] * cam[..., 0] / zs + K[..., 0, 2, None]
    y = K[..., 1, 1, None] * cam[..., 1] / zs + K[..., 1, 2, None]
    return torch.floor(x), torch.floor(y), z


def match_into(X, src_valid, depths_t, poses_t, Ks_t, threshold, pixel_tolerance, exclude=None):
    """Correspondences of G source frames' points X [G, m, 3] (valid mask [G, m]) into t target
    frames (depths_t [t, h, w], poses_t [t, 4, 4], Ks_t [t, 3, 3]); exclude [G, t] drops pairs
    (a frame and itself). Returns (source g, target, source point index, target pixel index).
    Dense over [G, t, m] until the final mask; the occlusion distance is measured in the target
    camera frame (a rigid motion preserves it), so no per-correspondence pose is gathered."""
    G, m = X.shape[:2]
    t, h, w = depths_t.shape
    cam = _camera(X[:, None], poses_t[None])  # [G, t, m, 3]
    col, row, z = _pixel_of(cam, Ks_t[None])
    ok = src_valid[:, None] & (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    if exclude is not None:
        ok &= ~exclude[:, :, None]
    pix = torch.where(ok, row * w + col, torch.zeros_like(col)).long()
    dj = torch.gather(depths_t.reshape(1, t, h * w).expand(G, t, h * w), 2, pix)
    ok &= dj > 0
    fx, fy = Ks_t[None, :, 0, 0, None], Ks_t[None, :, 1, 1, None]
    cx, cy = Ks_t[None, :, 0, 2, None], Ks_t[None, :, 1, 2, None]
    # Target pixel centre back-projected with its depth, in target camera coordinates.
    dx = cam[..., 0] - ((pix % w).to(X.dtype) + 0.5 - cx) / fx * dj
    dy = cam[..., 1] - ((pix // w).to(X.dtype) + 0.5 - cy) / fy * dj
    dz = cam[..., 2] - dj
    tol = torch.clamp(pixel_tolerance * dj / torch.minimum(fx, fy), min=threshold)
    ok &= dx * dx + dy * dy + dz * dz < tol * tol
    flat = torch.nonzero(ok.reshape(-1)).squeeze(1)
    g, rem = flat // (t * m), flat % (t * m)
    return g, rem // m, rem % m, pix.reshape(-1).index_select(0, flat)


def match_pixels(depth_i, pose_i, K_i, depth_j, pose_j, K_j, threshold: float = 0.02, pixel_tolerance: float = 1.5):
    """Pixel correspondences frame i -> frame j that pass the occlusion test.
    Returns (source pixel index, target pixel index), both row-major flat indices, as numpy."""
    dev = depth_i.device if isinstance(depth_i, torch.Tensor) else torch.device("cpu")
    di, dj = as_tensor(depth_i, dev), as_tensor(depth_j, dev)
    X = backproject_depth(di, as_tensor(pose_i, dev), as_tensor(K_i, dev))
    valid = (di.reshape(-1) > 0) & torch.isfinite(di.reshape(-1))
    _, _, src, pix = match_into(
        X[None], valid[None], dj[None], as_tensor(pose_j, dev)[None], as_tensor(K_j, dev)[None],
        threshold, pixel_tolerance,
    )
    return src.cpu().numpy(), pix.cpu().numpy()


