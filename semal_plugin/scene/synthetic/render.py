"""Rendering the synthetic room: procedural albedo, shading, the ray-casting renderer.

Each object draws a procedural texture (plain, stripes, checks, marble) that is a function of the
3D point (view-consistent), in two colours from one shared palette. Shading is Lambertian with one
fixed point light and hard shadows.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from ...geometry.rays import frame_rays
from .room import NOISE_BITS, TEX_KINDS, Room

_NOISE_PRIMES = np.array([73856093, 19349663, 83492791], dtype=np.int64)
_CORNERS = np.array([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]) @ _NOISE_PRIMES


def _value_noise(table: np.ndarray, q: np.ndarray, salt: np.ndarray) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] at lattice spacing 1, a function of the point only: random
    lattice values from `table` by a linear hash (so the 8 corners are the base index plus constants)."""
    fl = np.floor(q)
    w = q - fl
    w *= w * (3.0 - 2.0 * w)
    base = np.einsum("nj,j->n", fl.astype(np.int64), _NOISE_PRIMES) + salt  # einsum: matmul is slow on [N,3]
    c = table[(base[:, None] + _CORNERS) & ((1 << NOISE_BITS) - 1)].reshape(-1, 2, 2, 2)  # [N, x, y, z]
    c = c[..., 0] + (c[..., 1] - c[..., 0]) * w[:, 2, None, None]
    c = c[..., 0] + (c[..., 1] - c[..., 0]) * w[:, 1, None]
    return c[:, 0] + (c[:, 1] - c[:, 0]) * w[:, 0]


_GRAIN = np.array([[9.1, -4.3, 6.7], [-5.2, 8.8, 3.9], [3.3, 5.9, -9.4]]).T


def _albedo(room: Room, p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Procedural albedo of world points p [N,3] on geometries g [N]."""
    kind, freq, salt = room.tex_kind[g], room.tex_freq[g], room.tex_salt[g]
    q = p * freq[:, None]
    s = np.zeros(len(p))
    for k in range(TEX_KINDS):
        m = np.flatnonzero(kind == k)
        if m.size == 0:
            continue
        qm, gm = q[m], g[m]
        if k == 0:  # plain, faintly mottled
            s[m] = 0.3 * _value_noise(room.noise, 0.7 * qm, salt[m])
        elif k == 1:  # stripes
            s[m] = np.clip(0.5 + 2.5 * np.sin(2 * np.pi * np.einsum("nj,nj->n", qm, room.tex_axis[gm]) + room.tex_phase[gm]), 0, 1)
        elif k == 2:  # checks
            s[m] = np.floor(qm + room.tex_phase[gm, None] / (2 * np.pi)).sum(1) % 2
        else:  # marble
            n = 0.65 * _value_noise(room.noise, qm, salt[m]) + 0.35 * _value_noise(room.noise, 2.1 * qm, salt[m] + 7919)
            s[m] = np.clip((n - 0.35) / 0.3, 0, 1)
    c = room.tex_colors[g]
    grain = 1.0 + 0.025 * np.sin(np.einsum("nj,jk->nk", p, _GRAIN)).sum(1)  # cheap fine variation, also a function of the point
    return (c[:, 0] + (c[:, 1] - c[:, 0]) * s[:, None]) * grain[:, None]


def vis_colors() -> np.ndarray:
    """A fixed colour per raw id for the vis_sem_class previews (not seed dependent)."""
    lut = np.random.default_rng(12345).integers(40, 256, size=(256, 3)).astype(np.uint8)
    lut[0] = 0
    return lut


class Renderer:
    """Renders views of a room at one image size (hfov 90 deg, pixel centres at +0.5)."""

    def __init__(self, room: Room, width: int, height: int):
        self.room, self.width, self.height = room, width, height
        self.scene = room.raycasting_scene()
        self.K = intrinsics(width, height)
        # Camera-frame directions with unit z, exactly as semal_plugin.geometry.rays makes them.
        self.cam_dirs = frame_rays(self.K, np.eye(4), width, height)[1].astype(np.float64)
        # Open3D builds its BVH lazily on the first query: do it here, before frames render on threads.
        self.scene.cast_rays(o3d.core.Tensor(np.array([[0, 0, 1, 0, 0, 1]], dtype=np.float32)))

    def __call__(self, c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB uint8 [H,W,3], z-depth mm uint16 [H,W], raw class ids uint8 [H,W]."""
        room, scene = self.room, self.scene
        d = np.einsum("nj,ij->ni", self.cam_dirs, c2w[:3, :3])  # unit camera-z: t_hit is z-depth
        o = np.broadcast_to(c2w[:3, 3], d.shape)
        hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))
        t = hit["t_hit"].numpy().astype(np.float64)
        ok = np.isfinite(t)
        t = np.where(ok, t, 0.0)
        g = np.where(ok, hit["geometry_ids"].numpy(), 0).astype(np.int64)
        p = o + t[:, None] * d
        n = hit["primitive_normals"].numpy().astype(np.float64)
        facing = -np.sign(np.einsum("nj,nj->n", n, d) + 1e-12)  # normals towards the camera
        n *= (facing / np.maximum(np.linalg.norm(n, axis=1), 1e-12))[:, None]
        # Lambertian shading from one point light with hard shadows, plus ambient.
        to_light = room.light - p
        dist = np.sqrt(np.einsum("nj,nj->n", to_light, to_light))
        cos = np.clip(np.einsum("nj,nj->n", n, to_light) / np.maximum(dist, 1e-9), 0, 1)
        start = p + 1e-3 * n
        shadow = np.concatenate([start, room.light - start], 1).astype(np.float32)
        lit = ~scene.test_occlusions(o3d.core.Tensor(shadow), tnear=0.0, tfar=0.999).numpy()
        shade = 0.32 + 0.95 * cos * lit / (1.0 + 0.05 * dist**2)
        rgb = np.clip(_albedo(room, p, g) * (shade * ok)[:, None], 0, 1)
        raw = np.where(ok, room.raw_ids[g], 0)
        h, w = self.height, self.width
        return (
            np.round(rgb * 255).astype(np.uint8).reshape(h, w, 3),
            np.clip(np.round(t * 1000.0), 0, 65535).astype(np.uint16).reshape(h, w),
            raw.astype(np.uint8).reshape(h, w),
        )


def intrinsics(width: int, height: int) -> np.ndarray:
    """hfov 90 deg, as Replica (continuous K: centre at W/2, H/2; see load_replica)."""
    return np.array([[width / 2, 0.0, width / 2], [0.0, width / 2, height / 2], [0.0, 0.0, 1.0]])
