"""Mesh primitives and the furniture of the synthetic room, each piece added to a `Builder`.

Furniture is placed in a wall's local frame (u along the wall, v into the room, z up); small objects
are scattered on support rectangles without overlaps, at most a few per class so they stay rare.
The order of the random draws is part of the output: the same seed gives the same room.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d

if TYPE_CHECKING:
    from .room import Builder

Mesh = tuple[np.ndarray, np.ndarray]  # vertices [V, 3] float64, triangles [T, 3] int64

# At most this many instances of a small object class per room: keeps them rare (< ~0.2% of pixels).
_CAPS = {"plant": 2, "vase": 2, "bottle": 2, "bowl": 1, "cup": 3, "candle": 3, "remote": 2, "phone": 1, "book": 2, "lamp": 1}


# ---------------------------------------------------------------------------------------------
# Mesh primitives (Open3D's factories, placed with numpy)
# ---------------------------------------------------------------------------------------------


def _arrays(m: o3d.geometry.TriangleMesh) -> Mesh:
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def box(lo, hi) -> Mesh:
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    v, f = _arrays(o3d.geometry.TriangleMesh.create_box(*(hi - lo)))
    return v + lo, f


def cylinder(x: float, y: float, z0: float, r: float, h: float, res: int = 20) -> Mesh:
    """Upright cylinder with its bottom at z0."""
    v, f = _arrays(o3d.geometry.TriangleMesh.create_cylinder(r, h, res, 1))
    return v + (x, y, z0 + h / 2), f


def ellipsoid(centre, radii, res: int = 10) -> Mesh:
    v, f = _arrays(o3d.geometry.TriangleMesh.create_sphere(1.0, res))
    return v * np.asarray(radii) + np.asarray(centre), f


def moved(mesh: Mesh, R: np.ndarray, t) -> Mesh:
    return mesh[0] @ R.T + np.asarray(t, dtype=np.float64), mesh[1]


def merge(parts: list[Mesh]) -> Mesh:
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return np.concatenate([v for v, _ in parts]), np.concatenate([f + o for (_, f), o in zip(parts, offsets)])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass
class Frame:
    """Local furniture coordinates (u along a wall, v into the room, z up) -> world."""

    R: np.ndarray
    t: np.ndarray

    def __call__(self, mesh: Mesh) -> Mesh:
        return moved(mesh, self.R, self.t)


WORLD = Frame(np.eye(3), np.zeros(3))


# ---------------------------------------------------------------------------------------------
# Small objects
# ---------------------------------------------------------------------------------------------


def _small_object(name: str, rng: np.random.Generator) -> tuple[list[Mesh], float]:
    """Parts of a small object standing on z = 0 around the origin, and its footprint radius."""
    u = rng.uniform
    if name == "cup":
        r, h = u(0.035, 0.045), u(0.08, 0.11)
        return [cylinder(0, 0, 0, r, h), box((r - 0.005, -0.006, 0.25 * h), (r + 0.025, 0.006, 0.75 * h))], r + 0.03
    if name == "bottle":
        r, h = u(0.028, 0.04), u(0.17, 0.26)
        return [cylinder(0, 0, 0, r, h), cylinder(0, 0, h, 0.013, u(0.05, 0.08), 12)], r + 0.01
    if name == "bowl":
        r = u(0.07, 0.1)
        return [ellipsoid((0, 0, 0.1 * r), (r, r, 0.5 * r))], r + 0.01
    if name == "vase":
        r, h = u(0.045, 0.07), u(0.15, 0.3)
        return [cylinder(0, 0, 0, r, h), ellipsoid((0, 0, 0.35 * h), (1.3 * r, 1.3 * r, 0.35 * h))], 1.3 * r + 0.01
    if name == "remote":
        return [box((-0.025, -0.085, 0), (0.025, 0.085, 0.02))], 0.09
    if name == "phone":
        return [box((-0.037, -0.075, 0), (0.037, 0.075, 0.01))], 0.085
    if name == "candle":
        r = u(0.02, 0.03)
        return [cylinder(0, 0, 0, r, u(0.08, 0.15), 12)], r + 0.01
    if name == "book":  # a lying stack
        parts, z = [], 0.0
        for _ in range(int(rng.integers(1, 4))):
            w, d, t = u(0.13, 0.17), u(0.19, 0.25), u(0.02, 0.045)
            parts.append(moved(box((-w / 2, -d / 2, 0), (w / 2, d / 2, t)), rot_z(u(-0.2, 0.2)), (0, 0, z)))
            z += t
        return parts, 0.17
    if name == "plant":
        r, h = u(0.05, 0.075), u(0.09, 0.13)
        f = u(0.09, 0.14)
        return [cylinder(0, 0, 0, r, h), ellipsoid((0, 0, h + 0.7 * f), (f, f, 1.1 * f))], f + 0.01
    if name == "lamp":
        r = u(0.09, 0.13)
        stem = u(0.22, 0.32)
        return [
            cylinder(0, 0, 0, 0.07, 0.02),
            cylinder(0, 0, 0.02, 0.01, stem, 8),
            cylinder(0, 0, 0.02 + stem - 0.05, r, u(0.12, 0.17)),
        ], r + 0.01
    if name == "void":  # an unlabelled box
        s = u(0.06, 0.16, size=3)
        return [box((-s[0] / 2, -s[1] / 2, 0), (s[0] / 2, s[1] / 2, s[2]))], float(np.hypot(s[0], s[1]) / 2)
    raise ValueError(name)


def _scatter(b: Builder, frame: Frame, rect: tuple[float, float, float, float, float], names: list[str]) -> None:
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
                b.add(name, [frame(moved(p, rot_z(yaw), (pu, pv, z))) for p in parts])
                break


def _pick(rng: np.random.Generator, counts: dict[str, tuple[int, int]]) -> list[str]:
    """Object names with random counts in [lo, hi], in random order."""
    names = [n for n, (lo, hi) in counts.items() for _ in range(int(rng.integers(lo, hi + 1)))]
    return [names[i] for i in rng.permutation(len(names))]


def wall_frames(hx: float, hy: float) -> list[tuple[Frame, float]]:
    """The four walls as local frames (origin at a corner, u along the wall, v into the room)."""
    out = []
    for origin, yaw, length in (
        ((-hx, -hy), 0.0, 2 * hx),
        ((hx, -hy), np.pi / 2, 2 * hy),
        ((hx, hy), np.pi, 2 * hx),
        ((-hx, hy), -np.pi / 2, 2 * hy),
    ):
        out.append((Frame(rot_z(yaw), np.array([origin[0], origin[1], 0.0])), length))
    return out


# ---------------------------------------------------------------------------------------------
# Furniture
# ---------------------------------------------------------------------------------------------


def sofa(b: Builder, fr: Frame, L: float, occupied: list) -> None:
    rng, u = b.rng, b.rng.uniform
    sl = u(1.7, 2.2)
    u0 = u(1.0, L - 1.0 - sl)
    b.add("sofa", [fr(p) for p in (
        box((u0, 0.05, 0.0), (u0 + sl, 0.9, 0.42)),
        box((u0, 0.05, 0.42), (u0 + sl, 0.27, 0.85)),
        box((u0, 0.05, 0.42), (u0 + 0.18, 0.9, 0.62)),
        box((u0 + sl - 0.18, 0.05, 0.42), (u0 + sl, 0.9, 0.62)),
    )])  # fmt: skip
    n_pillows = int(rng.integers(1, 3))
    for k in range(n_pillows):
        w = u(0.32, 0.4)
        c = u0 + 0.18 + (k + 0.5) * (sl - 0.36) / n_pillows + u(-0.1, 0.1)
        pillow = box((-w / 2, -0.06, 0.0), (w / 2, 0.06, 0.34))
        b.add("pillow", [fr(moved(pillow, rot_z(u(-0.15, 0.15)) @ rot_x(0.3), (c, 0.36, 0.43)))])
    if rng.random() < 0.6:
        _scatter(b, fr, (u0 + 0.3, u0 + sl - 0.3, 0.5, 0.85, 0.42), _pick(rng, {"remote": (0, 1), "phone": (0, 1), "book": (0, 1)}))
    # a window above the sofa
    ww = u(1.0, 1.5)
    wc = u0 + sl / 2 + u(-0.2, 0.2)
    z1 = min(u(2.0, 2.3), b.room_height - 0.25)
    b.add("window", [fr(p) for p in (
        box((wc - ww / 2, 0.0, 1.05), (wc + ww / 2, 0.02, z1)),
        box((wc - ww / 2 - 0.05, 0.0, 0.99), (wc + ww / 2 + 0.05, 0.06, 1.05)),
        box((wc - ww / 2 - 0.05, 0.0, z1), (wc + ww / 2 + 0.05, 0.04, z1 + 0.05)),
        box((wc - 0.02, 0.0, 1.05), (wc + 0.02, 0.035, z1)),
    )])  # fmt: skip
    occupied.append((wc - ww / 2 - 0.05, wc + ww / 2 + 0.05, 0.0, z1 + 0.05))
    # a side table with a lamp next to the sofa
    su = u0 - 0.55 if u0 - 0.55 >= 0.75 else u0 + sl + 0.1
    if su + 0.45 <= L - 0.7:
        b.add("table", [fr(box((su, 0.05, 0.5), (su + 0.45, 0.5, 0.55)))]
              + [fr(box((su + a, 0.05 + c, 0.0), (su + a + 0.04, 0.09 + c, 0.5))) for a in (0.0, 0.41) for c in (0.0, 0.41)])
        _scatter(b, fr, (su, su + 0.45, 0.05, 0.5, 0.55), ["lamp"] + _pick(rng, {"cup": (0, 1), "phone": (0, 1), "candle": (0, 1)}))
    occupied.append((u0, u0 + sl, 0.0, 0.9))


def shelf(b: Builder, fr: Frame, L: float, occupied: list) -> None:
    rng, u = b.rng, b.rng.uniform
    w, d, h = u(0.8, 1.2), 0.32, u(1.6, 2.0)
    u0 = u(0.8, L - 0.8 - w)
    n_boards = int(rng.integers(4, 6))
    zs = np.linspace(0.08, h - 0.02, n_boards)
    parts = [box((u0, 0.0, 0.0), (u0 + 0.02, d, h)), box((u0 + w - 0.02, 0.0, 0.0), (u0 + w, d, h)),
             box((u0, 0.0, 0.0), (u0 + w, 0.01, h)), box((u0, 0.01, 0.0), (u0 + w, d, 0.08))]
    parts += [box((u0, 0.01, z - 0.02), (u0 + w, d, z)) for z in zs[1:]]
    b.add("shelf", [fr(p) for p in parts])
    for z0, z1 in zip(zs[:-1], zs[1:]):
        gap = z1 - z0 - 0.02
        bu = u0 + 0.02
        if rng.random() < 0.5:  # a short row of upright books
            bu += u(0.0, 0.3 * w)
            end = bu + u(0.1, 0.3) * w
            while bu < min(end, u0 + w - 0.07):
                t, bh, bd = u(0.02, 0.045), u(0.15, min(0.27, gap - 0.03)), u(0.14, 0.22)
                b.add("book", [fr(box((bu, 0.02, z0), (bu + t, 0.02 + bd, z0 + bh)))])
                bu += t + u(0.0, 0.008)
        items = {"vase": (0, 1), "bottle": (0, 1), "candle": (0, 1), "void": (0, 1), "plant": (0, 1)}
        _scatter(b, fr, (bu + 0.02, u0 + w - 0.02, 0.02, d, z0), _pick(rng, items))
    _scatter(b, fr, (u0, u0 + w, 0.0, d, zs[-1]), _pick(rng, {"plant": (0, 1), "vase": (0, 1), "void": (0, 1)}))
    occupied.append((u0, u0 + w, 0.0, h + 0.35))


def cabinet(b: Builder, fr: Frame, L: float, occupied: list) -> None:
    rng, u = b.rng, b.rng.uniform
    cl, h = u(1.2, 1.8), u(0.5, 0.75)
    u0 = u(0.9, L - 0.9 - cl)
    n_doors = int(rng.integers(2, 4))
    dw = (cl - 0.04) / n_doors
    parts = [box((u0, 0.02, 0.06), (u0 + cl, 0.47, h)), box((u0 + 0.03, 0.05, 0.0), (u0 + cl - 0.03, 0.44, 0.06))]
    for k in range(n_doors):
        a = u0 + 0.02 + k * dw
        parts.append(box((a + 0.005, 0.47, 0.09), (a + dw - 0.005, 0.485, h - 0.03)))
        parts.append(box((a + dw / 2 - 0.04, 0.485, h - 0.12), (a + dw / 2 + 0.04, 0.5, h - 0.1)))
    b.add("cabinet", [fr(p) for p in parts])
    tw = u(0.9, min(1.25, cl))
    tc = u0 + cl / 2 + u(-0.1, 0.1) * (cl - tw)
    th = 0.58 * tw
    b.add("tv", [fr(p) for p in (
        box((tc - 0.13, 0.1, h), (tc + 0.13, 0.26, h + 0.03)),
        box((tc - 0.03, 0.15, h + 0.03), (tc + 0.03, 0.18, h + 0.14)),
        box((tc - tw / 2, 0.12, h + 0.1), (tc + tw / 2, 0.16, h + 0.1 + th)),
    )])  # fmt: skip
    items = {"remote": (0, 1), "vase": (0, 1), "candle": (0, 2), "plant": (0, 1), "bowl": (0, 1), "bottle": (0, 1), "void": (0, 1)}
    _scatter(b, fr, (u0, tc - 0.15, 0.02, 0.47, h), _pick(rng, items))
    _scatter(b, fr, (tc + 0.15, u0 + cl, 0.02, 0.47, h), _pick(rng, items))
    occupied.append((u0, u0 + cl, 0.0, h))
    occupied.append((tc - tw / 2, tc + tw / 2, h, h + 0.1 + th))


def door(b: Builder, fr: Frame, L: float, occupied: list) -> None:
    u0 = b.rng.uniform(0.75, L - 1.75)  # clear of the corner clutter of the next wall
    b.add("door", [fr(p) for p in (
        box((u0, 0.0, 0.0), (u0 + 0.9, 0.04, 2.05)),
        box((u0 - 0.06, 0.0, 0.0), (u0, 0.06, 2.11)),
        box((u0 + 0.9, 0.0, 0.0), (u0 + 0.96, 0.06, 2.11)),
        box((u0, 0.0, 2.05), (u0 + 0.9, 0.06, 2.11)),
        box((u0 + 0.74, 0.04, 1.0), (u0 + 0.84, 0.09, 1.04)),
    )])  # fmt: skip
    occupied.append((u0 - 0.06, u0 + 0.96, 0.0, 2.11))
    if b.rng.random() < 0.7:  # an unlabelled light switch beside the door
        s = u0 + 1.05
        b.add("void", [fr(box((s, 0.0, 1.05), (s + 0.08, 0.015, 1.17)))])
        occupied.append((s, s + 0.08, 1.05, 1.17))


def wall_items(b: Builder, walls: list[tuple[Frame, float]], occupied: list[list], height: float) -> None:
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
            rect = (cu - w / 2 - 0.08, cu + w / 2 + 0.08, cz - hh / 2 - 0.08, cz + hh / 2 + 0.08)
            if any(rect[0] < o[1] and o[0] < rect[1] and rect[2] < o[3] and o[2] < rect[3] for o in occupied[k]):
                continue
            occupied[k].append(rect)
            if name == "clock":  # a disc facing into the room
                disc = moved(cylinder(0, 0, 0, w / 2, 0.04, 24), rot_x(-np.pi / 2), (cu, 0.0, cz))
                b.add("clock", [fr(disc)])
            elif name == "picture":
                b.add("picture", [fr(box((cu - w / 2, 0.0, cz - hh / 2), (cu + w / 2, 0.025, cz + hh / 2)))])
            else:
                b.add("void", [fr(box((cu - w / 2, 0.0, cz - hh / 2), (cu + w / 2, 0.01, cz + hh / 2)))])
            break


def dining(b: Builder) -> None:
    rng, u = b.rng, b.rng.uniform
    tl, tw = u(1.2, 1.6), u(0.75, 0.9)
    cx, cy = u(-0.3, 0.3), u(-0.2, 0.2)
    m = u(0.3, 0.5)
    b.add("rug", [box((cx - tl / 2 - m, cy - tw / 2 - m, 0.0), (cx + tl / 2 + m, cy + tw / 2 + m, 0.012))])
    x0, x1, y0, y1 = cx - tl / 2, cx + tl / 2, cy - tw / 2, cy + tw / 2
    legs = [box((x, y, 0.0), (x + 0.05, y + 0.05, 0.71)) for x in (x0 + 0.05, x1 - 0.1) for y in (y0 + 0.05, y1 - 0.1)]
    b.add("table", [box((x0, y0, 0.71), (x1, y1, 0.75))] + legs)
    slots = [(x0 - 0.3, cy, 0.0), (x1 + 0.3, cy, np.pi)]
    slots += [(cx + a * tl / 4, y, yaw) for a in (-1, 1) for y, yaw in ((y0 - 0.3, np.pi / 2), (y1 + 0.3, -np.pi / 2))]
    chair = [box((-0.21, -0.21, 0.43), (0.21, 0.21, 0.47)), box((-0.21, -0.21, 0.47), (-0.17, 0.21, 0.92))]
    chair += [box((x, y, 0.0), (x + 0.035, y + 0.035, 0.43)) for x in (-0.21, 0.175) for y in (-0.21, 0.175)]
    for k in rng.choice(len(slots), int(rng.integers(2, 5)), replace=False):
        x, y, yaw = slots[k]
        yaw += u(-0.25, 0.25)
        pull = u(0.0, 0.15)  # chair local +x faces the table; pulled out along -x
        R = rot_z(yaw)
        b.add("chair", [moved(p, R, (x, y, 0.0) - R @ (pull, 0.0, 0.0)) for p in chair])
    items = {"cup": (1, 2), "bottle": (0, 1), "bowl": (0, 1), "book": (0, 1), "remote": (0, 1), "phone": (0, 1),
             "candle": (0, 1), "vase": (0, 1), "plant": (0, 1), "lamp": (0, 0), "void": (0, 1)}  # fmt: skip
    for n, (_, hi) in items.items():  # every small class appears somewhere: what the room lacks goes on the table
        if not b.has(n):
            items[n] = (1, max(1, hi))
    _scatter(b, WORLD, (x0 + 0.02, x1 - 0.02, y0 + 0.02, y1 - 0.02, 0.75), _pick(rng, items))


def corner_clutter(b: Builder, walls: list[tuple[Frame, float]]) -> None:
    """Unlabelled storage boxes (void), stacked in one or two corners."""
    rng = b.rng
    for k in rng.choice(4, int(rng.integers(1, 3)), replace=False):
        fr, _ = walls[k]
        s = rng.uniform(0.25, 0.45)
        a, c = rng.uniform(0.06, 0.5 - s / 2, size=2)
        z = 0.0
        for _ in range(int(rng.integers(1, 3))):
            hb = s * rng.uniform(0.6, 1.0)
            b.add("void", [fr(box((a, c, z), (a + s, c + s, z + hb)))])
            z += hb
            s *= rng.uniform(0.6, 0.9)
