"""ScanNet scenes as exported by SensReader:

    <scene>/color/{f}.jpg          colour (1296x968)
    <scene>/depth/{f}.png          uint16 millimetres (640x480), optional folder
    <scene>/pose/{f}.txt           4x4 camera-to-world (OpenCV convention)
    <scene>/intrinsic/intrinsic_color.txt   4x4, top-left 3x3 is K of the colour camera
    <scene>/label-filt/{f}.png     uint16 ScanNet ids, 0 = void

Frames whose pose is -inf/NaN are skipped. Colour is resized to the working size (320x240, the
paper's), K scaled with it; labels and depth are resized with nearest neighbour. With
`scannetv2-labels.combined.tsv` (given, or found in the scene folder or its parent) ScanNet ids are
mapped to NYU40 (column `nyu40id`, names from `nyu40class`; unmapped ids become void).
"""

from __future__ import annotations

import csv
import re
import warnings
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .io import check_depth_dtype, check_rigid, check_same_size, modal_size, parallel_map, read_rgb, read_single, remap_labels, split_every
from .scene import Scene

LABEL_MAP_NAME = "scannetv2-labels.combined.tsv"
_FRAME = re.compile(r"(\d+)\.(?:jpg|jpeg|png)", re.IGNORECASE)


def read_label_map(path: Path) -> tuple[dict[int, int], dict[int, str]]:
    """ScanNet id -> NYU40 id, and NYU40 id -> NYU40 class name, from the combined tsv."""
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f, delimiter="\t")
            rows = list(reader)
            missing = {"id", "nyu40id"} - set(reader.fieldnames or ())
        if missing:
            raise InputError(f"{path}: the ScanNet label map has no column {' or '.join(sorted(missing))} (needs tab-separated columns id and nyu40id).")
        to_nyu = {int(r["id"]): int(r["nyu40id"]) for r in rows if r.get("nyu40id", "").strip()}
        names = {int(r["nyu40id"]): r.get("nyu40class", "") or f"class_{r['nyu40id']}" for r in rows if r.get("nyu40id", "").strip()}
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise InputError(f"{path}: cannot read the ScanNet label map ({e}; needs columns id and nyu40id).") from None
    if not to_nyu:
        raise InputError(f"{path}: the ScanNet label map has no rows.")
    return to_nyu, names


def _read_matrix(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: file not found.")
    try:
        m = np.loadtxt(path, dtype=np.float64)
    except ValueError as e:
        raise InputError(f"{path}: cannot parse the 4x4 matrix ({e}).") from None
    if m.shape != (4, 4):
        raise InputError(f"{path}: expected a 4x4 matrix, got shape {m.shape}.")
    return m


def load_scannet(
    path: Path,
    width: int = 320,
    height: int = 240,
    label_map: Path | None = None,
    train_stride: int = 5,
    test_offset: int | None = 2,
    frame_step: int = 1,
    near: float = 0.1,
    far: float = 10.0,
    depth: bool = True,
) -> Scene:
    """Load a SensReader export. `frame_step` thins the (30 fps) sequence before the split; with
    `depth=False` the depth/ folder is not read (the scene as an RGB-only capture)."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: directory not found.")
    if label_map is not None:
        label_map = Path(label_map)
        if not label_map.is_file():
            raise InputError(f"{label_map}: label map file not found.")
    else:
        label_map = next((d / LABEL_MAP_NAME for d in (path, path.parent) if (d / LABEL_MAP_NAME).is_file()), None)
    to_nyu, names = read_label_map(label_map) if label_map is not None else ({}, {})
    for sub in ("color", "pose", "label-filt"):
        if not (path / sub).is_dir():
            raise InputError(f"{path / sub}: folder not found (expected a ScanNet SensReader export).")
    K = _read_matrix(path / "intrinsic" / "intrinsic_color.txt")[:3, :3].copy()  # before any image is read
    stems = {}
    for f in (path / "color").iterdir():
        m = _FRAME.fullmatch(f.name)
        if m:
            stems[int(m.group(1))] = f
    if not stems:
        raise InputError(f"{path / 'color'}: no colour frames (<number>.jpg) found.")
    has_depth = depth and (path / "depth").is_dir()

    numbers, poses = [], []
    skipped = 0
    for i in sorted(stems):  # integer sort
        pose = _read_matrix(path / "pose" / f"{i}.txt")
        if not np.isfinite(pose).all():  # SensReader writes -inf for frames the tracker lost
            skipped += 1
            continue
        check_rigid(pose, f"{path / 'pose' / f'{i}.txt'} (frame {i})")
        for f in [path / "label-filt" / f"{i}.png"] + ([path / "depth" / f"{i}.png"] if has_depth else []):
            if not f.is_file():
                raise InputError(f"{f}: missing (colour frame {stems[i].name} has no matching file).")
        numbers.append(i)
        poses.append(pose)
    if skipped:
        warnings.warn(f"{path}: skipped {skipped} frame(s) with non-finite poses.", stacklevel=2)
    if not numbers:
        raise InputError(f"{path / 'pose'}: no frame has a finite pose.")
    if frame_step < 1:
        raise InputError(f"frame_step must be at least 1, got {frame_step}.")
    numbers, poses = numbers[::frame_step], poses[::frame_step]

    train_pos, test_pos = split_every(len(numbers), train_stride, test_offset)
    chosen = np.union1d(train_pos, test_pos)
    frames = [numbers[k] for k in chosen]

    color_files = [stems[i] for i in frames]
    colors = parallel_map(read_rgb, color_files)
    h0, w0 = modal_size(colors)
    check_same_size(colors, color_files, (h0, w0))
    area = cv2.INTER_AREA if width < w0 else cv2.INTER_LINEAR
    images = np.stack([cv2.resize(c, (width, height), interpolation=area) for c in colors])
    del colors

    def nearest(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, (width, height), interpolation=cv2.INTER_NEAREST)

    label_files = [path / "label-filt" / f"{i}.png" for i in frames]
    raw = np.stack(parallel_map(lambda f: nearest(read_single(f, "labels")), label_files)).astype(np.int32)

    depths = None
    if has_depth:
        # Depth (640x480) is resized onto the colour working grid, as Semantic-NeRF's ScanNet loader does.
        depth_files = [path / "depth" / f"{i}.png" for i in frames]
        raw_depths = parallel_map(lambda f: read_single(f, "depth"), depth_files)
        check_depth_dtype(raw_depths, depth_files)  # uint16 millimetres
        depths = np.stack([nearest(d) for d in raw_depths]).astype(np.float32) / 1000.0
        del raw_depths

    if to_nyu:
        lut = np.zeros(max(int(raw.max()), max(to_nyu)) + 1, dtype=np.int32)  # unknown ids -> 0 = void
        for sid, nid in to_nyu.items():
            lut[sid] = nid
        raw = lut[raw]
    labels, class_ids, class_names = remap_labels(raw, names, (0,), str(path / "label-filt"))

    # ScanNet's K puts pixel centres at integers; ours at +0.5 (semal_plugin.geometry.rays), then scale to the working size.
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    K[0] *= width / w0
    K[1] *= height / h0
    index = {k: j for j, k in enumerate(chosen)}
    return Scene(
        name=path.name,
        images=images,
        poses=np.stack(poses)[chosen],
        intrinsics=np.repeat(K[None], len(frames), axis=0),
        labels=labels,
        class_names=class_names,
        class_ids=class_ids,
        train_ids=np.array([index[k] for k in train_pos]),
        test_ids=np.array([index[k] for k in test_pos]),
        depths=depths,
        near=near,
        far=far,
        frame_names=[str(i) for i in frames],
    )
