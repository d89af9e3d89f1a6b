"""Scene loaders: the built-in synthetic room, Replica (Semantic-NeRF renders), ScanNet, nerfstudio.

Every loader returns a `Scene` in the core's conventions (OpenCV camera-to-world, continuous K with
pixel centres at +0.5, labels 0..C-1 with -1 = void, depth in metres) holding only the chosen
frames (train + test), and raises `InputError` with one sentence naming the file for bad input.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal, get_args

from ..errors import InputError
from .io import cache_root
from .nerfstudio import load_nerfstudio
from .replica import load_replica
from .scannet import load_scannet
from .scene import VOID, Scene

DataKind = Literal["synthetic", "replica", "scannet", "nerfstudio"]
"""The scene layouts `load_scene` reads (`--data`): the built-in room, Replica, ScanNet, transforms.json."""
KINDS: tuple[str, ...] = get_args(DataKind)


def load_scene(kind: str, path: Path | None, seed: int = 0, **options: Any) -> Scene:
    """Load a scene of `kind`. For synthetic, `path=None` is the cached built-in room of `seed`;
    a path is a generated scene folder, generated there first if it does not exist yet (synthetic
    `options`: width, height, num_frames, and cache_dir without a path). For the other kinds
    `options` go to the loader (e.g. train_stride; width/height for ScanNet). `depth=False`, for
    every kind: no sensor depth, as an RGB-only capture of the same scene."""
    if kind == "synthetic":
        from .synthetic import generate_synthetic, synthetic_scene  # Open3D's ray casting: only when asked

        depth = options.pop("depth", True)
        if path is None:
            scene = synthetic_scene(seed=seed, **options)
            return scene if depth else dataclasses.replace(scene, depths=None)
        path = Path(path)
        if not path.exists():
            generate_synthetic(path, seed=seed, **options)
        return load_replica(path, depth=depth)
    if kind not in KINDS:
        raise InputError(f"unknown dataset kind {kind!r}; choose one of {', '.join(KINDS)}.")
    if path is None:
        raise InputError(f"--data {kind} needs a path to the scene (--data-path).")
    loader = {"replica": load_replica, "scannet": load_scannet, "nerfstudio": load_nerfstudio}[kind]
    return loader(Path(path), **options)


__all__ = [
    "DataKind",
    "KINDS",
    "cache_root",
    "VOID",
    "Scene",
    "load_scene",
    "load_replica",
    "load_scannet",
    "load_nerfstudio",
]
