"""The built-in synthetic scene: a procedurally furnished room rendered with Open3D ray casting.

Why it looks the way it does: active-learning strategies only separate on scenes with many rare,
small classes, clutter and occlusion, and colours that do not give the class away. So the room is
full of small objects of rare classes, and one palette colours every object.

    room.py       the class table, the room of a seed and its camera path
    furniture.py  mesh primitives, furniture and small objects
    render.py     procedural textures, shading, the ray-casting renderer
    files.py      the Replica layout on disk, the cache, generate_synthetic, synthetic_scene
"""

from __future__ import annotations

from .files import GENERATOR_VERSION, default_cache_dir, generate_synthetic, synthetic_scene
from .render import Renderer, intrinsics
from .room import CLASSES, PALETTE, Room, build_room

__all__ = [
    "CLASSES",
    "GENERATOR_VERSION",
    "PALETTE",
    "Renderer",
    "Room",
    "build_room",
    "default_cache_dir",
    "generate_synthetic",
    "intrinsics",
    "synthetic_scene",
]
