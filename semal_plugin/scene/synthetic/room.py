"""The synthetic room of a seed: the class table, the furnished room and its camera path.

The room has walls/floor/ceiling, furniture along the walls and a central dining table, and many
small objects (cups, books, lamps, remotes, bottles, plants, picture frames, ...) on every surface.
One clutter class (storage boxes, switches) is unlabelled and written as raw id 0 = void. Raw ids
are sparse so loaders must remap them. Every random choice comes from np.random.default_rng(seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .furniture import (
    Mesh,
    box,
    cabinet,
    corner_clutter,
    dining,
    door,
    merge,
    shelf,
    sofa,
    wall_frames,
    wall_items,
)

# Raw ids with gaps (exercising the loaders' remap); 0 = void.
CLASSES: dict[int, str] = {
    0: "void",
    3: "wall", 5: "floor", 8: "ceiling", 11: "door", 13: "window", 16: "rug", 19: "table",
    22: "chair", 24: "sofa", 27: "shelf", 29: "cabinet", 31: "tv",
    34: "pillow", 36: "picture", 38: "book", 41: "lamp", 43: "plant", 45: "vase", 47: "bottle",
    50: "cup", 52: "bowl", 55: "remote", 57: "phone", 59: "candle", 62: "clock",
}  # fmt: skip
RAW_ID = {name: raw for raw, name in CLASSES.items()}

# One palette for every object, so colour alone never names the class.
PALETTE = np.array([
    (232, 226, 214), (200, 190, 170), (150, 140, 125), (110, 110, 115), (60, 62, 70),
    (140, 95, 60), (90, 60, 40), (90, 120, 160), (60, 90, 70), (170, 80, 60),
    (210, 170, 80), (70, 140, 140), (130, 50, 70), (180, 190, 200),
], dtype=np.float64) / 255.0  # fmt: skip

TEX_KINDS = 4  # plain, stripes, checks, marble
NOISE_BITS = 16  # the value-noise lattice table has 2^16 entries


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


class Builder:
    """Collects the room's meshes with their raw class id and texture parameters."""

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
            int(rng.choice(TEX_KINDS, p=[0.35, 0.2, 0.2, 0.25])),
            PALETTE[rng.choice(len(PALETTE), 2, replace=False)] * rng.uniform(0.85, 1.1),
            1.0 / np.exp(rng.uniform(np.log(lo), np.log(hi))),
            axis / np.linalg.norm(axis),
            rng.uniform(0, 2 * np.pi),
            int(rng.integers(1 << NOISE_BITS)),
        )

    def add(self, name: str, parts: list[Mesh], texture: tuple | None = None) -> None:
        mesh = merge(parts)
        self.meshes.append(mesh)
        self.raw.append(RAW_ID[name])
        self.tex.append(texture if texture is not None else self.texture(float(np.ptp(mesh[0], axis=0).max())))

    def has(self, name: str) -> bool:
        return RAW_ID[name] in self.raw


def build_room(seed: int = 0) -> Room:
    """The furnished room of a seed (independent of image size and frame count)."""
    rng = np.random.default_rng(seed)
    Lx, Ly, Lz = rng.uniform(5.4, 7.0), rng.uniform(4.4, 5.6), rng.uniform(2.6, 3.0)
    hx, hy, T = Lx / 2, Ly / 2, 0.1
    b = Builder(rng, Lz)
    b.add("floor", [box((-hx - T, -hy - T, -T), (hx + T, hy + T, 0.0))])
    b.add("ceiling", [box((-hx - T, -hy - T, Lz), (hx + T, hy + T, Lz + T))])
    wall_tex = b.texture(max(Lx, Ly))
    for lo, hi in (((-hx - T, -hy - T), (-hx, hy + T)), ((hx, -hy - T), (hx + T, hy + T)),
                   ((-hx, -hy - T), (hx, -hy)), ((-hx, hy), (hx, hy + T))):  # fmt: skip
        b.add("wall", [box((*lo, 0.0), (*hi, Lz))], wall_tex)
    walls = wall_frames(hx, hy)
    occupied: list[list] = [[] for _ in walls]
    roles = [sofa, shelf, cabinet, door]
    for k, role in enumerate(rng.permutation(4)):
        roles[role](b, walls[k][0], walls[k][1], occupied[k])
    wall_items(b, walls, occupied, Lz)
    dining(b)
    corner_clutter(b, walls)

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
        noise=rng.random(1 << NOISE_BITS),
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
