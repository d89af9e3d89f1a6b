"""Replica renders in the layout Semantic-NeRF uses:

    <scene>/Sequence_1/rgb/rgb_{i}.png                 colour
    <scene>/Sequence_1/depth/depth_{i}.png             uint16 millimetres (optional folder)
    <scene>/Sequence_1/semantic_class/semantic_class_{i}.png   uint8 raw class ids, 0 = void
                                                       (optional with labels_optional: a scene a
                                                       person labels; classes from classes_file)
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
    check_depth_dtype,
    check_rigid,
    check_same_size,
    find_class_names,
    frame_number,
    parallel_map,
    read_class_names,
    read_rgb,
    read_single,
    remap_labels,
    label_free_classes,
    modal_size,
    split_every,
)
from .scene import VOID, Scene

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
    if not path.read_text(errors="replace").strip():
        raise InputError(f"{path}: the file is empty (expected one flattened 4x4 camera-to-world matrix per line).")
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise InputError(f"{path}: cannot parse the poses ({e}).") from None
    if rows.shape[1] != 16:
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
    labels_optional: bool = False,
    depth: bool = True,
) -> Scene:
    """Load a Replica sequence; `path` is the scene folder (holding Sequence_1/) or Sequence_1 itself.
    `width`/`height` resize on load (the paper works at 320x240; Semantic-NeRF's renders are 640x480).
    With `labels_optional`, a sequence without semantic_class/ loads with every pixel void and the
    classes of `classes_file` (or classes.json / info_semantic.json beside it): a person labels it.
    With `depth=False` the depth/ folder is not read at all: the scene is what an RGB-only capture gives."""
    path = Path(path)
    seq = _sequence_dir(path)
    numbers = sorted(
        n for f in (seq / "rgb").iterdir() if (n := frame_number(f.name, _RGB)) is not None
    )  # integer sort: frame 10 after frame 9, not after frame 1
    if not numbers:
        raise InputError(f"{seq / 'rgb'}: no rgb_<i>.png frames found.")
    has_depth = depth and (seq / "depth").is_dir()
    has_labels = not labels_optional or (seq / "semantic_class").is_dir()
    # Every frame must be complete, chosen or not: a label or depth file without its rgb would
    # silently shift the train/test split onto other frames.
    pattern = {"semantic_class": re.compile(r"semantic_class_(\d+)\.png"), "depth": re.compile(r"depth_(\d+)\.png")}
    have = set(numbers)
    for sub, pat in pattern.items():
        if (seq / sub).is_dir() and (sub != "depth" or has_depth):
            for f in sorted((seq / sub).iterdir()):
                n = frame_number(f.name, pat)
                if n is not None and n not in have:
                    raise InputError(f"{seq / 'rgb' / f'rgb_{n}.png'}: missing ({f.name} has no rgb frame).")
    for i in numbers:
        needed = [seq / "semantic_class" / f"semantic_class_{i}.png"] if has_labels else []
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
        check_rigid(traj[i], f"{traj_file}, line {i + 1} (frame {i})")

    train_pos, test_pos = split_every(len(numbers), train_stride, test_offset)
    chosen = np.union1d(train_pos, test_pos)
    frames = [numbers[k] for k in chosen]

    def frame_files(i: int) -> list[Path]:  # rgb, then semantic_class (if any), then depth (if any)
        files = [seq / "rgb" / f"rgb_{i}.png"] + ([seq / "semantic_class" / f"semantic_class_{i}.png"] if has_labels else [])
        return files + ([seq / "depth" / f"depth_{i}.png"] if has_depth else [])

    def read_frame(i: int) -> list[np.ndarray]:
        files = frame_files(i)
        return [read_rgb(files[0])] + ([read_single(files[1], "semantic labels")] if has_labels else []) + (
            [read_single(files[-1], "depth")] if has_depth else []
        )

    loaded = parallel_map(read_frame, frames)
    ref = modal_size([x[0] for x in loaded])
    files = [frame_files(i) for i in frames]
    for arrays, fs in zip(loaded, files):
        check_same_size(arrays, fs, ref)
    if has_depth:
        check_depth_dtype([x[-1] for x in loaded], [fs[-1] for fs in files])  # uint16 millimetres
    h, w = ref if width is None or height is None else (height, width)
    if (h, w) != ref:  # working size: colour by area, labels and depth by nearest neighbour
        loaded = [[cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA if k == 0 else cv2.INTER_NEAREST)
                   for k, a in enumerate(arrays)] for arrays in loaded]  # fmt: skip
    images = np.stack([x[0] for x in loaded])
    raw = np.stack([x[1] for x in loaded]) if has_labels else None
    # mm -> m; 0 stays "no measurement"
    depths = np.stack([x[-1] for x in loaded]).astype(np.float32) / 1000.0 if has_depth else None
    del loaded

    if classes_file is not None:
        names = read_class_names(Path(classes_file))
    else:
        names = find_class_names([seq, seq.parent], ["classes.json", "info_semantic.json"])
    if has_labels:
        labels, class_ids, class_names = remap_labels(raw, names, (0,), str(seq / "semantic_class"))
    else:
        class_ids, class_names = label_free_classes(names, f"{seq}: has no semantic_class/ folder (no labels)")
        labels = np.full(images.shape[:3], VOID, np.int16)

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
