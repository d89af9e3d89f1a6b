"""The synthetic room on disk: the Replica layout of Semantic-NeRF, loaded by `load_replica`.

    out_dir/Sequence_1/rgb/rgb_{i}.png, depth/depth_{i}.png (uint16 mm z-depth),
    semantic_class/semantic_class_{i}.png (uint8 raw ids) and vis_sem_class_{i}.png (colour view),
    traj_w_c.txt (flattened camera-to-world, OpenCV convention, world z up),
    out_dir/classes.json (raw id -> name), out_dir/synthetic.json (generator parameters).

`void=True` writes the room as a real capture looks (docs/departures.md#void-aware-selection): surfaces nobody annotated
(ceiling, doors, cabinets, shelves) are labelled void, and glass and screens (windows, the tv) are
void with no sensor depth (0), like the holes of a depth camera.

The same seed gives byte-identical files. Built-in scenes are cached per seed, size, frame count
and GENERATOR_VERSION.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ...errors import InputError
from ..io import cache_root, parallel_map
from ..replica import load_replica
from ..scene import Scene
from .render import Renderer, vis_colors
from .room import CLASSES, RAW_ID, build_room

GENERATOR_VERSION = 1  # part of the cache key: bump when the output changes
UNANNOTATED = ("ceiling", "door", "cabinet", "shelf")  # void=True: labelled void, depth kept
HOLES = ("window", "tv")  # void=True: labelled void, sensor depth 0


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cannot encode {path}")
    path.write_bytes(buf.tobytes())


def _make_void(depth: np.ndarray, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The void variant of one frame's depth and raw labels (module docstring)."""
    holes = np.isin(raw, [RAW_ID[n] for n in HOLES])
    raw = np.where(holes | np.isin(raw, [RAW_ID[n] for n in UNANNOTATED]), 0, raw).astype(raw.dtype)
    return np.where(holes, 0, depth).astype(depth.dtype), raw


def _write_scene(out: Path, seed: int, width: int, height: int, num_frames: int, void: bool = False) -> None:
    room = build_room(seed)
    render = Renderer(room, width, height)
    poses = room.camera_poses(num_frames)
    seq = out / "Sequence_1"
    for sub in ("rgb", "depth", "semantic_class"):
        (seq / sub).mkdir(parents=True)
    vis = vis_colors()

    def write(i: int) -> None:
        rgb, depth, raw = render(poses[i])
        if void:
            depth, raw = _make_void(depth, raw)
        _write_png(seq / "rgb" / f"rgb_{i}.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        _write_png(seq / "depth" / f"depth_{i}.png", depth)
        _write_png(seq / "semantic_class" / f"semantic_class_{i}.png", raw)
        _write_png(seq / "semantic_class" / f"vis_sem_class_{i}.png", cv2.cvtColor(vis[raw], cv2.COLOR_RGB2BGR))

    parallel_map(write, range(num_frames))
    np.savetxt(seq / "traj_w_c.txt", poses.reshape(num_frames, 16), fmt="%.10f")
    (out / "classes.json").write_text(json.dumps({str(k): v for k, v in CLASSES.items()}, indent=1))
    params = {"generator_version": GENERATOR_VERSION, "seed": seed, "width": width, "height": height, "num_frames": num_frames, "void": void}
    (out / "synthetic.json").write_text(json.dumps(params, indent=1))


def _generate(out_dir: Path, seed: int, width: int, height: int, num_frames: int, exist_ok: bool, void: bool = False) -> Path:
    """Write into a hidden sibling, then rename: a half-written scene is never visible."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        _write_scene(tmp, seed, width, height, num_frames, void)
        try:
            os.replace(tmp, out_dir)  # atomic; also replaces an empty directory
        except OSError:
            if not (exist_ok and (out_dir / "Sequence_1" / "traj_w_c.txt").is_file()):
                raise InputError(f"{out_dir}: already exists and is not empty; choose a new directory.") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # only left behind if another writer won the race
    return out_dir


def generate_synthetic(
    out_dir: Path, seed: int = 0, width: int = 320, height: int = 240, num_frames: int = 150, void: bool = False
) -> Path:
    """Render the room of `seed` into out_dir (the Replica layout; void: module docstring)."""
    if width < 2 or height < 2 or num_frames < 1:
        raise InputError(f"synthetic scene: need width, height >= 2 and num_frames >= 1, got {width}x{height}, {num_frames}.")
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(f"{out_dir}: already exists and is not empty; choose a new directory.")
    return _generate(out_dir, seed, width, height, num_frames, exist_ok=False, void=void)


def default_cache_dir() -> Path:
    """The built-in rooms' folder in the cache (semal_plugin.scene.io.cache_root)."""
    return cache_root() / "synthetic"


def synthetic_scene(
    seed: int = 0, width: int = 320, height: int = 240, num_frames: int = 150, cache_dir: Path | None = None,
    void: bool = False, **replica_options,
) -> Scene:
    """The built-in scene of `seed`, generated once into the cache and loaded like Replica
    (`replica_options` go to load_replica, e.g. its train/test split)."""
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    tag = "-void" if void else ""
    folder = root / f"room-v{GENERATOR_VERSION}-seed{seed}-{width}x{height}-{num_frames}{tag}"
    if not folder.exists():
        _generate(folder, seed, width, height, num_frames, exist_ok=True, void=void)
    return replace(load_replica(folder, **replica_options), name=f"synthetic-room-seed{seed}{tag}")
