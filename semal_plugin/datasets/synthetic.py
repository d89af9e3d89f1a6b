"""The built-in synthetic scene: a procedurally furnished room rendered with Open3D ray casting.

Why it looks the way it does (REFERENCE.md, "Findings measured here"): strategies only separate on
scenes with many rare, small classes, clutter and occlusion, and colours that do not give the class
away. So the room has walls/floor/ceiling, furniture along the walls and a central dining table, and
many small objects (cups, books, lamps, remotes, bottles, plants, picture frames, ...) on every
surface; each object draws a procedural texture (plain, stripes, checks, marble) that is a function
of the 3D point (view-consistent), in two colours from one shared palette. Shading is Lambertian
with one fixed point light and hard shadows. One clutter class (storage boxes, switches) is
unlabelled and written as raw id 0 = void. Raw ids are sparse so loaders must remap them.

The output is the Replica layout of Semantic-NeRF (REFERENCE.md), loaded by `load_replica`:
    out_dir/Sequence_1/rgb/rgb_{i}.png, depth/depth_{i}.png (uint16 mm z-depth),
    semantic_class/semantic_class_{i}.png (uint8 raw ids) and vis_sem_class_{i}.png (colour view),
    traj_w_c.txt (flattened camera-to-world, OpenCV convention, world z up),
    out_dir/classes.json (raw id -> name), out_dir/synthetic.json (generator parameters).
Every random choice comes from np.random.default_rng(seed): the same seed gives byte-identical files.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from ..errors import InputError
from ..rays import frame_rays
from ..scene import Scene
from .replica import load_replica, parallel_map

GENERATOR_VERSION = 1  # part of the cache key: bump when the output changes

# Raw ids with gaps (exercising the loaders' remap); 0 = void.
CLASSES: dict[int, str] = {
    0: "void",
    3: "wall", 5: "floor", 8: "ceiling", 11: "door", 13: "window", 16: "rug", 19: "table",
    22: "chair", 24: "sofa", 27: "shelf", 29: "cabinet", 31: "tv",
    34: "pillow", 36: "picture", 38: "book", 41: "lamp", 43: "plant", 45: "vase", 47: "bottle",
    50: "cup", 52: "bowl", 55: "remote", 57: "phone", 59: "candle", 62: "clock",
}  # fmt: skip
_ID = {name: raw for raw, name in CLASSES.items()}
# At most this many instances of a small object class per room: keeps them rare (< ~0.2% of pixels).
_CAPS = {"plant": 2, "vase": 2, "bottle": 2, "bowl": 1, "cup": 3, "candle": 3, "remote": 2, "phone": 1, "book": 2, "lamp": 1}

# One palette for every object, so colour alone never names the class.
PALETTE = np.array([
    (232, 226, 214), (200, 190, 170), (150, 140, 125), (110, 110, 115), (60, 62, 70),
    (140, 95, 60), (90, 60, 40), (90, 120, 160), (60, 90, 70), (170, 80, 60),
    (210, 170, 80), (70, 140, 140), (130, 50, 70), (180, 190, 200),
], dtype=np.float64) / 255.0  # fmt: skip

Mesh = tuple[np.ndarray, np.ndarray]  # vertices [V, 3] float64, triangles [T, 3] int64
_TEX_KINDS = 4  # plain, stripes, checks, marble


# ---------------------------------------------------------------------------------------------
# Mesh primitives (Open3D's factories, placed with numpy)
# ---------------------------------------------------------------------------------------------


def _arrays(m: o3d.geometry.TriangleMesh) -> Mesh:
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def _box(lo, hi) -> Mesh:
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    v, f = _arrays(o3d.geometry.TriangleMesh.create_box(*(hi - lo)))
    return v + lo, f


def _cylinder(x: float, y: float, z0: float, r: float, h: float, res: int = 20) -> Mesh:
    """Upright cylinder with its bottom at z0."""
    v, f = _arrays(o3d.geometry.TriangleMesh.create_cylinder(r, h, res, 1))
    return v + (x, y, z0 + h / 2), f


def _ellipsoid(centre, radii, res: int = 10) -> Mesh:
    v, f = _arrays(o3d.geometry.TriangleMesh.create_sphere(1.0, res))
    return v * np.asarray(radii) + np.asarray(centre), f


def _moved(mesh: Mesh, R: np.ndarray, t) -> Mesh:
    return mesh[0] @ R.T + np.asarray(t, dtype=np.float64), mesh[1]


def _merge(parts: list[Mesh]) -> Mesh:
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return np.concatenate([v for v, _ in parts]), np.concatenate([f + o for (_, f), o in zip(parts, offsets)])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass
class _Frame:
    """Local furniture coordinates (u along a wall, v into the room, z up) -> world."""

    R: np.ndarray
    t: np.ndarray

    def __call__(self, mesh: Mesh) -> Mesh:
        return _moved(mesh, self.R, self.t)


_WORLD = _Frame(np.eye(3), np.zeros(3))


# ---------------------------------------------------------------------------------------------
# The room
# ---------------------------------------------------------------------------------------------


@dataclass
class Room:
    size: np.ndarray  # (Lx, Ly, Lz) metres; x, y centred on 0, floor at z = 0
    meshes: list[Mesh]  # one per Open3D geometry id
    raw_ids: np.ndarray  # [G] raw class id per geometry (0 = void)
    tex_kind: np.ndarray  # [G] texture kind
    tex_colors: np.ndarray  # [G, 2, 3] two palette colours
    tex_freq: np.ndarray  # [G] 1 / period (1/m)
    tex_axis: np.ndarray  # [G, 3] stripe direction
    tex_phase: np.ndarray  # [G]
    tex_salt: np.ndarray  # [G] int64 offset into the noise table
    noise: np.ndarray  # [2^16] lattice values of the value noise
    light: np.ndarray  # [3] point light position
    path: np.ndarray  # camera path parameters (see camera_poses)

    def raycasting_scene(self) -> o3d.t.geometry.RaycastingScene:
        scene = o3d.t.geometry.RaycastingScene()
        for v, f in self.meshes:
            scene.add_triangles(
                o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32))
            )
        return scene

    def camera_poses(self, num_frames: int) -> np.ndarray:
        """A closed smooth loop: an ellipse around the room at varying height, looking across the
        room at targets that wander between the central table and the far walls. [N, 4, 4] OpenCV."""
        margin, th0, *ph = self.path
        hx, hy = self.size[0] / 2, self.size[1] / 2
        t = np.arange(num_frames) / num_frames
        a = 2 * np.pi * t + th0
        rad = 1.0 + 0.06 * np.sin(2 * np.pi * 2 * t + ph[0])
        pos = np.stack(
            [(hx - margin) * rad * np.cos(a), (hy - margin) * rad * np.sin(a), 1.55 + 0.22 * np.sin(2 * np.pi * 3 * t + ph[1])],
            -1,
        )
        ta = a + np.pi + 0.75 * np.sin(2 * np.pi * 2 * t + ph[2])
        rho = 0.5 + 0.3 * np.sin(2 * np.pi * 3 * t + ph[3])
        target = np.stack(
            [(hx - 0.5) * rho * np.cos(ta), (hy - 0.5) * rho * np.sin(ta), 0.75 + 0.4 * np.sin(2 * np.pi * 2 * t + ph[4])], -1
        )
        f = target - pos
        f /= np.linalg.norm(f, axis=1, keepdims=True)
        r = np.cross(f, [0.0, 0.0, 1.0])
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        y = np.cross(f, r)  # OpenCV: x right, y down, z forward
        poses = np.tile(np.eye(4), (num_frames, 1, 1))
        poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2], poses[:, :3, 3] = r, y, f, pos
        return poses


class _Builder:
    def __init__(self, rng: np.random.Generator, room_height: float):
        self.rng = rng
        self.room_height = room_height
        self.placed: dict[str, int] = {}  # small objects placed by _scatter, per class
        self.meshes: list[Mesh] = []
        self.raw: list[int] = []
        self.tex: list[tuple] = []

    def texture(self, extent: float) -> tuple:
        """Random texture parameters; the pattern period grows with the object (no sub-pixel moire
        on walls, visible stripes on cups)."""
        rng = self.rng
        axis = rng.normal(size=3)
        lo, hi = np.clip(0.08 * extent, 0.03, 0.3), np.clip(0.4 * extent, 0.1, 0.8)
        return (
            int(rng.choice(_TEX_KINDS, p=[0.35, 0.2, 0.2, 0.25])),
            PALETTE[rng.choice(len(PALETTE), 2, replace=False)] * rng.uniform(0.85, 1.1),
            1.0 / np.exp(rng.uniform(np.log(lo), np.log(hi))),
            axis / np.linalg.norm(axis),
            rng.uniform(0, 2 * np.pi),
            int(rng.integers(1 << _NOISE_BITS)),
        )

    def add(self, name: str, parts: list[Mesh], texture: tuple | None = None) -> None:
        mesh = _merge(parts)
        self.meshes.append(mesh)
        self.raw.append(_ID[name])
        self.tex.append(texture if texture is not None else self.texture(float(np.ptp(mesh[0], axis=0).max())))


def _small_object(name: str, rng: np.random.Generator) -> tuple[list[Mesh], float]:
    """Parts of a small object standing on z = 0 around the origin, and its footprint radius."""
    u = rng.uniform
    if name == "cup":
        r, h = u(0.035, 0.045), u(0.08, 0.11)
        return [_cylinder(0, 0, 0, r, h), _box((r - 0.005, -0.006, 0.25 * h), (r + 0.025, 0.006, 0.75 * h))], r + 0.03
    if name == "bottle":
        r, h = u(0.028, 0.04), u(0.17, 0.26)
        return [_cylinder(0, 0, 0, r, h), _cylinder(0, 0, h, 0.013, u(0.05, 0.08), 12)], r + 0.01
    if name == "bowl":
        r = u(0.07, 0.1)
        return [_ellipsoid((0, 0, 0.1 * r), (r, r, 0.5 * r))], r + 0.01
    if name == "vase":
        r, h = u(0.045, 0.07), u(0.15, 0.3)
        return [_cylinder(0, 0, 0, r, h), _ellipsoid((0, 0, 0.35 * h), (1.3 * r, 1.3 * r, 0.35 * h))], 1.3 * r + 0.01
    if name == "remote":
        return [_box((-0.025, -0.085, 0), (0.025, 0.085, 0.02))], 0.09
    if name == "phone":
        return [_box((-0.037, -0.075, 0), (0.037, 0.075, 0.01))], 0.085
    if name == "candle":
        r = u(0.02, 0.03)
        return [_cylinder(0, 0, 0, r, u(0.08, 0.15), 12)], r + 0.01
    if name == "book":  # a lying stack
        parts, z = [], 0.0
        for _ in range(int(rng.integers(1, 4))):
            w, d, t = u(0.13, 0.17), u(0.19, 0.25), u(0.02, 0.045)
            parts.append(_moved(_box((-w / 2, -d / 2, 0), (w / 2, d / 2, t)), _rot_z(u(-0.2, 0.2)), (0, 0, z)))
            z += t
        return parts, 0.17
    if name == "plant":
        r, h = u(0.05, 0.075), u(0.09, 0.13)
        f = u(0.09, 0.14)
        return [_cylinder(0, 0, 0, r, h), _ellipsoid((0, 0, h + 0.7 * f), (f, f, 1.1 * f))], f + 0.01
    if name == "lamp":
        r = u(0.09, 0.13)
        stem = u(0.22, 0.32)
        return [
            _cylinder(0, 0, 0, 0.07, 0.02),
            _cylinder(0, 0, 0.02, 0.01, stem, 8),
            _cylinder(0, 0, 0.02 + stem - 0.05, r, u(0.12, 0.17)),
        ], r + 0.01
    if name == "void":  # an unlabelled box
        s = u(0.06, 0.16, size=3)
        return [_box((-s[0] / 2, -s[1] / 2, 0), (s[0] / 2, s[1] / 2, s[2]))], float(np.hypot(s[0], s[1]) / 2)
    raise ValueError(name)


def _scatter(b: _Builder, frame: _Frame, rect: tuple[float, float, float, float, float], names: list[str]) -> None:
    """Place small objects on a support rectangle (u0, u1, v0, v1, z) without overlaps."""
    u0, u1, v0, v1, z = rect
    rng = b.rng
    placed: list[tuple[float, float, float]] = []
    for name in names:
        parts, r = _small_object(name, rng)
        yaw = rng.uniform(0, 2 * np.pi)
        if u1 - u0 < 2 * r or v1 - v0 < 2 * r or b.placed.get(name, 0) >= _CAPS.get(name, 99):
            continue
        for _ in range(25):
            pu, pv = rng.uniform(u0 + r, u1 - r), rng.uniform(v0 + r, v1 - r)
            if all(np.hypot(pu - qu, pv - qv) >= r + qr for qu, qv, qr in placed):
                placed.append((pu, pv, r))
                b.placed[name] = b.placed.get(name, 0) + 1
                b.add(name, [frame(_moved(p, _rot_z(yaw), (pu, pv, z))) for p in parts])
                break


def _pick(rng: np.random.Generator, counts: dict[str, tuple[int, int]]) -> list[str]:
    """Object names with random counts in [lo, hi], in random order."""
    names = [n for n, (lo, hi) in counts.items() for _ in range(int(rng.integers(lo, hi + 1)))]
    return [names[i] for i in rng.permutation(len(names))]


def _wall_frames(hx: float, hy: float) -> list[tuple[_Frame, float]]:
    """The four walls as local frames (origin at a corner, u along the wall, v into the room)."""
    out = []
    for origin, yaw, length in (
        ((-hx, -hy), 0.0, 2 * hx),
        ((hx, -hy), np.pi / 2, 2 * hy),
        ((hx, hy), np.pi, 2 * hx),
        ((-hx, hy), -np.pi / 2, 2 * hy),
    ):
        out.append((_Frame(_rot_z(yaw), np.array([origin[0], origin[1], 0.0])), length))
    return out


def _sofa(b: _Builder, fr: _Frame, L: float, occupied: list) -> None:
    rng, u = b.rng, b.rng.uniform
    sl = u(1.7, 2.2)
    u0 = u(1.0, L - 1.0 - sl)
    b.add("sofa", [fr(p) for p in (
        _box((u0, 0.05, 0.0), (u0 + sl, 0.9, 0.42)),
        _box((u0, 0.05, 0.42), (u0 + sl, 0.27, 0.85)),
        _box((u0, 0.05, 0.42), (u0 + 0.18, 0.9, 0.62)),
        _box((u0 + sl - 0.18, 0.05, 0.42), (u0 + sl, 0.9, 0.62)),
    )])  # fmt: skip
    n_pillows = int(rng.integers(1, 3))
    for k in range(n_pillows):
        w = u(0.32, 0.4)
        c = u0 + 0.18 + (k + 0.5) * (sl - 0.36) / n_pillows + u(-0.1, 0.1)
        pillow = _box((-w / 2, -0.06, 0.0), (w / 2, 0.06, 0.34))
        b.add("pillow", [fr(_moved(pillow, _rot_z(u(-0.15, 0.15)) @ _rot_x(0.3), (c, 0.36, 0.43)))])
    if rng.random() < 0.6:
        _scatter(b, fr, (u0 + 0.3, u0 + sl - 0.3, 0.5, 0.85, 0.42), _pick(rng, {"remote": (0, 1), "phone": (0, 1), "book": (0, 1)}))
    # a window above the sofa
    ww = u(1.0, 1.5)
    wc = u0 + sl / 2 + u(-0.2, 0.2)
    z1 = min(u(2.0, 2.3), b.room_height - 0.25)
    b.add("window", [fr(p) for p in (
        _box((wc - ww / 2, 0.0, 1.05), (wc + ww / 2, 0.02, z1)),
        _box((wc - ww / 2 - 0.05, 0.0, 0.99), (wc + ww / 2 + 0.05, 0.06, 1.05)),
        _box((wc - ww / 2 - 0.05, 0.0, z1), (wc + ww / 2 + 0.05, 0.04, z1 + 0.05)),
        _box((wc - 0.02, 0.0, 1.05), (wc + 0.02, 0.035, z1)),
    )])  # fmt: skip
    occupied.append((wc - ww / 2 - 0.05, wc + ww / 2 + 0.05, 0.0, z1 + 0.05))
    # a side table with a lamp next to the sofa
    su = u0 - 0.55 if u0 - 0.55 >= 0.75 else u0 + sl + 0.1
    if su + 0.45 <= L - 0.7:
        b.add("table", [fr(_box((su, 0.05, 0.5), (su + 0.45, 0.5, 0.55)))]
              + [fr(_box((su + a, 0.05 + c, 0.0), (su + a + 0.04, 0.09 + c, 0.5))) for a in (0.0, 0.41) for c in (0.0, 0.41)])
        _scatter(b, fr, (su, su + 0.45, 0.05, 0.5, 0.55), ["lamp"] + _pick(rng, {"cup": (0, 1), "phone": (0, 1), "candle": (0, 1)}))
    occupied.append((u0, u0 + sl, 0.0, 0.9))


def _shelf(b: _Builder, fr: _Frame, L: float, occupied: list) -> None:
    rng, u = b.rng, b.rng.uniform
    w, d, h = u(0.8, 1.2), 0.32, u(1.6, 2.0)
    u0 = u(0.8, L - 0.8 - w)
    n_boards = int(rng.integers(4, 6))
    zs = np.linspace(0.08, h - 0.02, n_boards)
    parts = [_box((u0, 0.0, 0.0), (u0 + 0.02, d, h)), _box((u0 + w - 0.02, 0.0, 0.0), (u0 + w, d, h)),
             _box((u0, 0.0, 0.0), (u0 + w, 0.01, h)), _box((u0, 0.01, 0.0), (u0 + w, d, 0.08))]
    parts += [_box((u0, 0.01, z - 0.02), (u0 + w, d, z)) for z in zs[1:]]
    b.add("shelf", [fr(p) for p in parts])
    for z0, z1 in zip(zs[:-1], zs[1:]):
        gap = z1 - z0 - 0.02
        bu = u0 + 0.02
        if rng.random() < 0.5:  # a short row of upright books
            bu += u(0.0, 0.3 * w)
            end = bu + u(0.1, 0.3) * w
            while bu < min(end, u0 + w - 0.07):
                t, bh, bd = u(0.02, 0.045), u(0.15, min(0.27, gap - 0.03)), u(0.14, 0.22)
                b.add("book", [fr(_box((bu, 0.02, z0), (bu + t, 0.02 + bd, z0 + bh)))])
                bu += t + u(0.0, 0.008)
        items = {"vase": (0, 1), "bottle": (0, 1), "candle": (0, 1), "void": (0, 1), "plant": (0, 1)}
        _scatter(b, fr, (bu + 0.02, u0 + w - 0.02, 0.02, d, z0), _pick(rng, items))
    _scatter(b, fr, (u0, u0 + w, 0.0, d, zs[-1]), _pick(rng, {"plant": (0, 1), "vase": (0, 1), "void": (0, 1)}))
    occupied.append((u0, u0 + w, 0.0, h + 0.35))


def _cabinet(b: _Builder, fr: _Frame, L: float, occupied: list) -> None:
    rng, u = b.rng, b.rng.uniform
    cl, h = u(1.2, 1.8), u(0.5, 0.75)
    u0 = u(0.9, L - 0.9 - cl)
    n_doors = int(rng.integers(2, 4))
    dw = (cl - 0.04) / n_doors
    parts = [_box((u0, 0.02, 0.06), (u0 + cl, 0.47, h)), _box((u0 + 0.03, 0.05, 0.0), (u0 + cl - 0.03, 0.44, 0.06))]
    for k in range(n_doors):
        a = u0 + 0.02 + k * dw
        parts.append(_box((a + 0.005, 0.47, 0.09), (a + dw - 0.005, 0.485, h - 0.03)))
        parts.append(_box((a + dw / 2 - 0.04, 0.485, h - 0.12), (a + dw / 2 + 0.04, 0.5, h - 0.1)))
    b.add("cabinet", [fr(p) for p in parts])
    tw = u(0.9, min(1.25, cl))
    tc = u0 + cl / 2 + u(-0.1, 0.1) * (cl - tw)
    th = 0.58 * tw
    b.add("tv", [fr(p) for p in (
        _box((tc - 0.13, 0.1, h), (tc + 0.13, 0.26, h + 0.03)),
        _box((tc - 0.03, 0.15, h + 0.03), (tc + 0.03, 0.18, h + 0.14)),
        _box((tc - tw / 2, 0.12, h + 0.1), (tc + tw / 2, 0.16, h + 0.1 + th)),
    )])  # fmt: skip
    items = {"remote": (0, 1), "vase": (0, 1), "candle": (0, 2), "plant": (0, 1), "bowl": (0, 1), "bottle": (0, 1), "void": (0, 1)}
    _scatter(b, fr, (u0, tc - 0.15, 0.02, 0.47, h), _pick(rng, items))
    _scatter(b, fr, (tc + 0.15, u0 + cl, 0.02, 0.47, h), _pick(rng, items))
    occupied.append((u0, u0 + cl, 0.0, h))
    occupied.append((tc - tw / 2, tc + tw / 2, h, h + 0.1 + th))


def _door(b: _Builder, fr: _Frame, L: float, occupied: list) -> None:
    u0 = b.rng.uniform(0.75, L - 1.75)  # clear of the corner clutter of the next wall
    b.add("door", [fr(p) for p in (
        _box((u0, 0.0, 0.0), (u0 + 0.9, 0.04, 2.05)),
        _box((u0 - 0.06, 0.0, 0.0), (u0, 0.06, 2.11)),
        _box((u0 + 0.9, 0.0, 0.0), (u0 + 0.96, 0.06, 2.11)),
        _box((u0, 0.0, 2.05), (u0 + 0.9, 0.06, 2.11)),
        _box((u0 + 0.74, 0.04, 1.0), (u0 + 0.84, 0.09, 1.04)),
    )])  # fmt: skip
    occupied.append((u0 - 0.06, u0 + 0.96, 0.0, 2.11))
    if b.rng.random() < 0.7:  # an unlabelled light switch beside the door
        s = u0 + 1.05
        b.add("void", [fr(_box((s, 0.0, 1.05), (s + 0.08, 0.015, 1.17)))])
        occupied.append((s, s + 0.08, 1.05, 1.17))


def _wall_items(b: _Builder, walls: list[tuple[_Frame, float]], occupied: list[list], height: float) -> None:
    """Picture frames, a clock and an unlabelled vent on free wall space."""
    rng, u = b.rng, b.rng.uniform
    items = ["picture"] * int(rng.integers(1, 3)) + ["clock"] + ["void"] * int(rng.integers(0, 2))
    for name in items:
        for _ in range(40):
            k = int(rng.integers(4))
            fr, L = walls[k]
            if name == "picture":
                w, hh = u(0.2, 0.32), u(0.16, 0.26)
            elif name == "clock":
                w = hh = 2 * u(0.1, 0.14)
            else:
                w, hh = u(0.2, 0.35), u(0.1, 0.15)
            cu, cz = u(0.4 + w / 2, L - 0.4 - w / 2), u(1.35, min(2.0, height - 0.3 - hh / 2))
            box = (cu - w / 2 - 0.08, cu + w / 2 + 0.08, cz - hh / 2 - 0.08, cz + hh / 2 + 0.08)
            if any(box[0] < o[1] and o[0] < box[1] and box[2] < o[3] and o[2] < box[3] for o in occupied[k]):
                continue
            occupied[k].append(box)
            if name == "clock":  # a disc facing into the room
                disc = _moved(_cylinder(0, 0, 0, w / 2, 0.04, 24), _rot_x(-np.pi / 2), (cu, 0.0, cz))
                b.add("clock", [fr(disc)])
            elif name == "picture":
                b.add("picture", [fr(_box((cu - w / 2, 0.0, cz - hh / 2), (cu + w / 2, 0.025, cz + hh / 2)))])
            else:
                b.add("void", [fr(_box((cu - w / 2, 0.0, cz - hh / 2), (cu + w / 2, 0.01, cz + hh / 2)))])
            break


def _dining(b: _Builder) -> None:
    rng, u = b.rng, b.rng.uniform
    tl, tw = u(1.2, 1.6), u(0.75, 0.9)
    cx, cy = u(-0.3, 0.3), u(-0.2, 0.2)
    m = u(0.3, 0.5)
    b.add("rug", [_box((cx - tl / 2 - m, cy - tw / 2 - m, 0.0), (cx + tl / 2 + m, cy + tw / 2 + m, 0.012))])
    x0, x1, y0, y1 = cx - tl / 2, cx + tl / 2, cy - tw / 2, cy + tw / 2
    legs = [_box((x, y, 0.0), (x + 0.05, y + 0.05, 0.71)) for x in (x0 + 0.05, x1 - 0.1) for y in (y0 + 0.05, y1 - 0.1)]
    b.add("table", [_box((x0, y0, 0.71), (x1, y1, 0.75))] + legs)
    slots = [(x0 - 0.3, cy, 0.0), (x1 + 0.3, cy, np.pi)]
    slots += [(cx + a * tl / 4, y, yaw) for a in (-1, 1) for y, yaw in ((y0 - 0.3, np.pi / 2), (y1 + 0.3, -np.pi / 2))]
    chair = [_box((-0.21, -0.21, 0.43), (0.21, 0.21, 0.47)), _box((-0.21, -0.21, 0.47), (-0.17, 0.21, 0.92))]
    chair += [_box((x, y, 0.0), (x + 0.035, y + 0.035, 0.43)) for x in (-0.21, 0.175) for y in (-0.21, 0.175)]
    for k in rng.choice(len(slots), int(rng.integers(2, 5)), replace=False):
        x, y, yaw = slots[k]
        yaw += u(-0.25, 0.25)
        pull = u(0.0, 0.15)  # chair local +x faces the table; pulled out along -x
        R = _rot_z(yaw)
        b.add("chair", [_moved(p, R, (x, y, 0.0) - R @ (pull, 0.0, 0.0)) for p in chair])
    items = {"cup": (1, 2), "bottle": (0, 1), "bowl": (0, 1), "book": (0, 1), "remote": (0, 1), "phone": (0, 1),
             "candle": (0, 1), "vase": (0, 1), "plant": (0, 1), "lamp": (0, 0), "void": (0, 1)}  # fmt: skip
    for n, (_, hi) in items.items():  # every small class appears somewhere: what the room lacks goes on the table
        if _ID[n] not in b.raw:
            items[n] = (1, max(1, hi))
    _scatter(b, _WORLD, (x0 + 0.02, x1 - 0.02, y0 + 0.02, y1 - 0.02, 0.75), _pick(rng, items))


def _corner_clutter(b: _Builder, walls: list[tuple[_Frame, float]]) -> None:
    """Unlabelled storage boxes (void), stacked in one or two corners."""
    rng = b.rng
    for k in rng.choice(4, int(rng.integers(1, 3)), replace=False):
        fr, _ = walls[k]
        s = rng.uniform(0.25, 0.45)
        a, c = rng.uniform(0.06, 0.5 - s / 2, size=2)
        z = 0.0
        for _ in range(int(rng.integers(1, 3))):
            hb = s * rng.uniform(0.6, 1.0)
            b.add("void", [fr(_box((a, c, z), (a + s, c + s, z + hb)))])
            z += hb
            s *= rng.uniform(0.6, 0.9)


def build_room(seed: int = 0) -> Room:
    """The furnished room of a seed (independent of image size and frame count)."""
    rng = np.random.default_rng(seed)
    Lx, Ly, Lz = rng.uniform(5.4, 7.0), rng.uniform(4.4, 5.6), rng.uniform(2.6, 3.0)
    hx, hy, T = Lx / 2, Ly / 2, 0.1
    b = _Builder(rng, Lz)
    b.add("floor", [_box((-hx - T, -hy - T, -T), (hx + T, hy + T, 0.0))])
    b.add("ceiling", [_box((-hx - T, -hy - T, Lz), (hx + T, hy + T, Lz + T))])
    wall_tex = b.texture(max(Lx, Ly))
    for lo, hi in (((-hx - T, -hy - T), (-hx, hy + T)), ((hx, -hy - T), (hx + T, hy + T)),
                   ((-hx, -hy - T), (hx, -hy)), ((-hx, hy), (hx, hy + T))):  # fmt: skip
        b.add("wall", [_box((*lo, 0.0), (*hi, Lz))], wall_tex)
    walls = _wall_frames(hx, hy)
    occupied: list[list] = [[] for _ in walls]
    roles = [_sofa, _shelf, _cabinet, _door]
    for k, role in enumerate(rng.permutation(4)):
        roles[role](b, walls[k][0], walls[k][1], occupied[k])
    _wall_items(b, walls, occupied, Lz)
    _dining(b)
    _corner_clutter(b, walls)

    kind, colors, freq, axis, phase, salt = zip(*b.tex)
    light = np.array([rng.uniform(-0.3, 0.3) * hx, rng.uniform(-0.3, 0.3) * hy, Lz - 0.3])
    room = Room(
        size=np.array([Lx, Ly, Lz]),
        meshes=b.meshes,
        raw_ids=np.array(b.raw, dtype=np.uint8),
        tex_kind=np.array(kind),
        tex_colors=np.stack(colors),
        tex_freq=np.array(freq),
        tex_axis=np.stack(axis),
        tex_phase=np.array(phase),
        tex_salt=np.array(salt, dtype=np.int64),
        noise=rng.random(1 << _NOISE_BITS),
        light=light,
        path=np.concatenate([[0.95, rng.uniform(0, 2 * np.pi)], rng.uniform(0, 2 * np.pi, size=5)]),
    )
    _check_path(room)
    return room


def _check_path(room: Room) -> None:
    """Cameras must stay in free space, >= 0.3 m from every surface (so every z-depth exceeds
    near = 0.1 even in the image corners); widen the margin from the walls until they do."""
    scene = room.raycasting_scene()
    for _ in range(5):
        pos = room.camera_poses(720)[:, :3, 3].astype(np.float32)
        dist = scene.compute_distance(o3d.core.Tensor(pos)).numpy()
        up = np.concatenate([pos, np.tile(np.float32([0, 0, 1]), (len(pos), 1))], 1)
        crossings = scene.count_intersections(o3d.core.Tensor(up)).numpy()
        if dist.min() >= 0.3 and (crossings % 2 == 0).all():  # odd = inside a closed mesh
            return
        room.path[0] += 0.1
    raise RuntimeError("synthetic room: no collision-free camera path found")


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------


_NOISE_BITS = 16
_NOISE_PRIMES = np.array([73856093, 19349663, 83492791], dtype=np.int64)
_CORNERS = np.array([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]) @ _NOISE_PRIMES


def _value_noise(table: np.ndarray, q: np.ndarray, salt: np.ndarray) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] at lattice spacing 1, a function of the point only: random
    lattice values from `table` by a linear hash (so the 8 corners are the base index plus constants)."""
    fl = np.floor(q)
    w = q - fl
    w *= w * (3.0 - 2.0 * w)
    base = np.einsum("nj,j->n", fl.astype(np.int64), _NOISE_PRIMES) + salt  # einsum: matmul is slow on [N,3]
    c = table[(base[:, None] + _CORNERS) & ((1 << _NOISE_BITS) - 1)].reshape(-1, 2, 2, 2)  # [N, x, y, z]
    c = c[..., 0] + (c[..., 1] - c[..., 0]) * w[:, 2, None, None]
    c = c[..., 0] + (c[..., 1] - c[..., 0]) * w[:, 1, None]
    return c[:, 0] + (c[:, 1] - c[:, 0]) * w[:, 0]


_GRAIN = np.array([[9.1, -4.3, 6.7], [-5.2, 8.8, 3.9], [3.3, 5.9, -9.4]]).T


def _albedo(room: Room, p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Procedural albedo of world points p [N,3] on geometries g [N]."""
    kind, freq, salt = room.tex_kind[g], room.tex_freq[g], room.tex_salt[g]
    q = p * freq[:, None]
    s = np.zeros(len(p))
    for k in range(_TEX_KINDS):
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


def _vis_colors() -> np.ndarray:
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
        # Camera-frame directions with unit z, exactly as semal_plugin.rays makes them.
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


# ---------------------------------------------------------------------------------------------
# Files and cache
# ---------------------------------------------------------------------------------------------


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cannot encode {path}")
    path.write_bytes(buf.tobytes())


def _write_scene(out: Path, seed: int, width: int, height: int, num_frames: int) -> None:
    room = build_room(seed)
    render = Renderer(room, width, height)
    poses = room.camera_poses(num_frames)
    seq = out / "Sequence_1"
    for sub in ("rgb", "depth", "semantic_class"):
        (seq / sub).mkdir(parents=True)
    vis = _vis_colors()

    def write(i: int) -> None:
        rgb, depth, raw = render(poses[i])
        _write_png(seq / "rgb" / f"rgb_{i}.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        _write_png(seq / "depth" / f"depth_{i}.png", depth)
        _write_png(seq / "semantic_class" / f"semantic_class_{i}.png", raw)
        _write_png(seq / "semantic_class" / f"vis_sem_class_{i}.png", cv2.cvtColor(vis[raw], cv2.COLOR_RGB2BGR))

    parallel_map(write, range(num_frames))
    np.savetxt(seq / "traj_w_c.txt", poses.reshape(num_frames, 16), fmt="%.10f")
    (out / "classes.json").write_text(json.dumps({str(k): v for k, v in CLASSES.items()}, indent=1))
    params = {"generator_version": GENERATOR_VERSION, "seed": seed, "width": width, "height": height, "num_frames": num_frames}
    (out / "synthetic.json").write_text(json.dumps(params, indent=1))


def _generate(out_dir: Path, seed: int, width: int, height: int, num_frames: int, exist_ok: bool) -> Path:
    """Write into a hidden sibling, then rename: a half-written scene is never visible."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        _write_scene(tmp, seed, width, height, num_frames)
        try:
            os.replace(tmp, out_dir)  # atomic; also replaces an empty directory
        except OSError:
            if not (exist_ok and (out_dir / "Sequence_1" / "traj_w_c.txt").is_file()):
                raise InputError(f"{out_dir}: already exists and is not empty; choose a new directory.") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # only left behind if another writer won the race
    return out_dir


def generate_synthetic(out_dir: Path, seed: int = 0, width: int = 320, height: int = 240, num_frames: int = 150) -> Path:
    """Render the room of `seed` into out_dir (the Replica layout); returns out_dir."""
    if width < 2 or height < 2 or num_frames < 1:
        raise InputError(f"synthetic scene: need width, height >= 2 and num_frames >= 1, got {width}x{height}, {num_frames}.")
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(f"{out_dir}: already exists and is not empty; choose a new directory.")
    return _generate(out_dir, seed, width, height, num_frames, exist_ok=False)


def default_cache_dir() -> Path:
    """$SEMAL_PLUGIN_CACHE/synthetic, or ~/.cache/semal-plugin/synthetic."""
    root = os.environ.get("SEMAL_PLUGIN_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "semal-plugin") / "synthetic"


def synthetic_scene(
    seed: int = 0, width: int = 320, height: int = 240, num_frames: int = 150, cache_dir: Path | None = None,
    **replica_options,
) -> Scene:
    """The built-in scene of `seed`, generated once into the cache and loaded like Replica
    (`replica_options` go to load_replica, e.g. its train/test split)."""
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    folder = root / f"room-v{GENERATOR_VERSION}-seed{seed}-{width}x{height}-{num_frames}"
    if not folder.exists():
        _generate(folder, seed, width, height, num_frames, exist_ok=True)
    return replace(load_replica(folder, **replica_options), name=f"synthetic-room-seed{seed}")
