"""Replica renders in the layout Semantic-NeRF uses:

    <scene>/Sequence_1/rgb/rgb_{i}.png                 colour
    <scene>/Sequence_1/depth/depth_{i}.png             uint16 millimetres (optional folder)
    <scene>/Sequence_1/semantic_class/semantic_class_{i}.png   uint8 raw class ids, 0 = void
    <scene>/Sequence_1/traj_w_c.txt                    one flattened 4x4 camera-to-world per line

Only the chosen frames (train + test) are loaded; their raw ids are remapped to 0..C-1.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .io import (
    check_same_size,
    find_class_names,
    frame_number,
    parallel_map,
    read_class_names,
    read_rgb,
    read_single,
    remap_labels,
    split_every,
)
from .scene import Scene

_RGB = re.compile(r"rgb_(\d+)\.png")


def _sequence_dir(path: Path) -> Path:
    if not path.is_dir():
        raise InputError(f"{path}: directory not found.")
    if (path / "rgb").is_dir():
        return path
    if (path / "Sequence_1" / "rgb").is_dir():
        return path / "Sequence_1"
    raise InputError(f"{path}: no rgb/ folder here or in Sequence_1/ (expected the Replica layout of Semantic-NeRF).")


def read_traj(path: Path) -> np.ndarray:
    """[N, 4, 4] camera-to-world poses from traj_w_c.txt (non-finite rows are kept; callers decide)."""
    if not path.is_file():
        raise InputError(f"{path}: file not found.")
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise InputError(f"{path}: cannot parse the poses ({e}).") from None
    if rows.size == 0 or rows.shape[1] != 16:
        raise InputError(f"{path}: expected one flattened 4x4 matrix (16 numbers) per line, got {rows.shape[1]} per line.")
    return rows.reshape(-1, 4, 4)


def load_replica(
    path: Path,
    train_stride: int = 5,
    test_offset: int | None = 2,
    classes_file: Path | None = None,
    near: float = 0.1,
    far: float = 10.0,
    width: int | None = None,
    height: int | None = None,
) -> Scene:
    """Load a Replica sequence; `path` is the scene folder (holding Sequence_1/) or Sequence_1 itself.
    `width`/`height` resize on load (the paper works at 320x240; Semantic-NeRF's renders are 640x480)."""
    path = Path(path)
    seq = _sequence_dir(path)
    numbers = sorted(
        n for f in (seq / "rgb").iterdir() if (n := frame_number(f.name, _RGB)) is not None
    )  # integer sort: frame 10 after frame 9, not after frame 1
    if not numbers:
        raise InputError(f"{seq / 'rgb'}: no rgb_<i>.png frames found.")
    has_depth = (seq / "depth").is_dir()
    for i in numbers:  # every frame must be complete, chosen or not
        needed = [seq / "semantic_class" / f"semantic_class_{i}.png"]
        if has_depth:
            needed.append(seq / "depth" / f"depth_{i}.png")
        for f in needed:
            if not f.is_file():
                raise InputError(f"{f}: missing (rgb_{i}.png has no matching file).")

    traj_file = seq / "traj_w_c.txt"
    traj = read_traj(traj_file)
    if numbers[-1] >= len(traj):
        raise InputError(f"{traj_file}: has {len(traj)} poses but frame rgb_{numbers[-1]}.png needs line {numbers[-1] + 1}.")
    for i in numbers:
        if not np.isfinite(traj[i]).all():
            raise InputError(f"{traj_file}: the pose on line {i + 1} (frame {i}) is not finite.")

    train_pos, test_pos = split_every(len(numbers), train_stride, test_offset)
    chosen = np.union1d(train_pos, test_pos)
    frames = [numbers[k] for k in chosen]

    ref = read_rgb(seq / "rgb" / f"rgb_{frames[0]}.png").shape[:2]
    h, w = ref if width is None or height is None else (height, width)

    def read_frame(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        files = [seq / "rgb" / f"rgb_{i}.png", seq / "semantic_class" / f"semantic_class_{i}.png"]
        arrays = [read_rgb(files[0]), read_single(files[1], "semantic labels")]
        if has_depth:
            files.append(seq / "depth" / f"depth_{i}.png")
            arrays.append(read_single(files[2], "depth"))
        check_same_size(arrays, files, ref)
        if (h, w) != ref:  # working size: colour by area, labels and depth by nearest neighbour
            arrays = [cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA if k == 0 else cv2.INTER_NEAREST)
                      for k, a in enumerate(arrays)]  # fmt: skip
        return arrays[0], arrays[1], arrays[2] if has_depth else None

    loaded = parallel_map(read_frame, frames)
    images = np.stack([x[0] for x in loaded])
    raw = np.stack([x[1] for x in loaded])
    # mm -> m; 0 stays "no measurement"
    depths = np.stack([x[2] for x in loaded]).astype(np.float32) / 1000.0 if has_depth else None
    del loaded

    if classes_file is not None:
        names = read_class_names(Path(classes_file))
    else:
        names = find_class_names([seq, seq.parent], ["classes.json", "info_semantic.json"])
    labels, class_ids, class_names = remap_labels(raw, names, (0,), str(seq / "semantic_class"))

    # hfov 90 deg: fx = fy = W/2. Semantic-NeRF's cx = (W-1)/2 is for rays through integer pixel
    # coordinates; our K is continuous with pixel centres at +0.5 (semal_plugin.geometry.rays), so
    # the same rays need cx = W/2, cy = H/2.
    # (Defined at the source size, then scaled with the working size.)
    fy = ref[1] / 2.0 * h / ref[0]
    K = np.array([[w / 2.0, 0.0, w / 2.0], [0.0, fy, h / 2.0], [0.0, 0.0, 1.0]])
    index = {k: j for j, k in enumerate(chosen)}
    return Scene(
        name=(seq.parent.name if seq.name.startswith("Sequence") else seq.name) or "replica",
        images=images,
        poses=traj[frames],
        intrinsics=np.repeat(K[None], len(frames), axis=0),
        labels=labels,
        class_names=class_names,
        class_ids=class_ids,
        train_ids=np.array([index[k] for k in train_pos]),
        test_ids=np.array([index[k] for k in test_pos]),
        depths=depths,
        near=near,
        far=far,
        frame_names=[f"rgb_{i}" for i in frames],
    )
