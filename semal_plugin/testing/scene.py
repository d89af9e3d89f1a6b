"""The scene the contract suites run on: the built-in synthetic room at its tiny size, rendered
locally (Open3D ray casting) and cached like every built-in room; nothing is downloaded."""

from __future__ import annotations

from functools import lru_cache

from ..scene import Scene

TINY = {"seed": 0, "width": 64, "height": 48, "num_frames": 40}  # 8 training and 8 test frames


@lru_cache(maxsize=1)
def tiny_scene() -> Scene:
    """The tiny built-in room (64x48, 40 frames of which 8 train and 8 test), with sensor depth."""
    from ..scene.synthetic import synthetic_scene

    return synthetic_scene(**TINY)
