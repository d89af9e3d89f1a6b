"""Replica renders in the layout Semantic-NeRF uses (REFERENCE.md, "Replica renders").

    <scene>/Sequence_1/rgb/rgb_{i}.png                 colour
    <scene>/Sequence_1/depth/depth_{i}.png             uint16 millimetres (optional folder)
    <scene>/Sequence_1/semantic_class/semantic_class_{i}.png   uint8 raw class ids, 0 = void
    <scene>/Sequence_1/traj_w_c.txt                    one flattened 4x4 camera-to-world per line

Only the chosen frames (train + test) are loaded; their raw ids are remapped to 0..C-1.
This module also holds the small helpers the other loaders share (image reading with clear errors,
integer frame sorting, the raw-id remap, the every-k split).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from ..errors import InputError
from ..scene import VOID, Scene

T = TypeVar("T")
R = TypeVar("R")

# ---------------------------------------------------------------------------------------------
# Shared loader helpers
# ---------------------------------------------------------------------------------------------


def parallel_map(fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
    """Decode files on a few threads (cv2 releases the GIL); exceptions propagate in order."""
    items = list(items)
    if len(items) < 4:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=4) as pool:
        return list(pool.map(fn, items))


def _imread(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: file not found.")
    data = np.fromfile(path, dtype=np.uint8)  # fromfile + imdecode also handles non-ASCII paths
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise InputError(f"{path}: cannot decode the image (corrupt or not an image file).")
    return image


def read_rgb(path: Path) -> np.ndarray:
    """[H, W, 3] uint8 RGB (alpha dropped, 16-bit scaled down, grey expanded)."""
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.dtype != np.uint8:
        raise InputError(f"{path}: colour images must be 8 or 16 bit, got {image.dtype}.")
    if image.ndim == 2:
        return np.repeat(image[..., None], 3, axis=2)
    if image.shape[2] == 4:
        image = image[..., :3]
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_single(path: Path, what: str) -> np.ndarray:
    """A single-channel 8- or 16-bit PNG (labels, depth) read unchanged."""
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise InputError(
            f"{path}: {what} must be a single-channel 8- or 16-bit image, got shape {image.shape} {image.dtype}."
        )
    return image


def frame_number(name: str, pattern: re.Pattern[str]) -> int | None:
    m = pattern.fullmatch(name)
    return int(m.group(1)) if m else None


def natural_key(text: str) -> tuple:
    """Sort key that orders embedded integers numerically ("frame_2" < "frame_10")."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))


def split_every(n: int, train_stride: int, test_offset: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Semantic-NeRF's split (REFERENCE.md): train = positions 0, s, 2s, ...; test = train + offset
    where that frame exists. `test_offset=None` gives no test frames."""
    if train_stride < 1:
        raise InputError(f"train_stride must be at least 1, got {train_stride}.")
    train = np.arange(0, n, train_stride)
    if test_offset is None:
        return train, np.zeros(0, dtype=np.int64)
    if test_offset % train_stride == 0:
        raise InputError(
            f"test_offset {test_offset} is a multiple of train_stride {train_stride}: test frames would be training frames."
        )
    test = train + test_offset
    return train, test[(test >= 0) & (test < n)]


def remap_labels(
    raw: np.ndarray, names: dict[int, str], void_ids: Sequence[int] = (0,), source: str = "labels"
) -> tuple[np.ndarray, list[int], list[str]]:
    """Raw ids present in `raw` -> 0..C-1 in ascending raw-id order; void ids (and negative
    values) -> -1. Works when no void pixel exists (REFERENCE.md: the reference breaks there)."""
    present = np.unique(raw)
    keep = present[~np.isin(present, np.asarray(list(void_ids), dtype=present.dtype)) & (present >= 0)]
    if keep.size == 0:
        raise InputError(f"{source}: every pixel of the chosen frames is void; there is nothing to learn.")
    if keep.max() >= 2**16:
        raise InputError(f"{source}: raw class id {int(keep.max())} is too large (limit 65535).")
    lut = np.full(int(present.max()) + 1, VOID, dtype=np.int16)
    lut[keep] = np.arange(keep.size, dtype=np.int16)
    labels = np.where(raw >= 0, lut[np.clip(raw, 0, None)], VOID).astype(np.int16)
    class_ids = [int(i) for i in keep]
    return labels, class_ids, [names.get(i, f"class_{i}") for i in class_ids]


def read_class_names(path: Path) -> dict[int, str]:
    """Class names from a JSON file in one of these forms:
    {"3": "wall", ...}; [{"id": 3, "name": "wall"}, ...]; {"classes": [{"id": 3, "name": "wall"}, ...]}
    (the last is Replica's info_semantic.json)."""
    try:
        data = json.loads(path.read_text())
        if isinstance(data, dict) and "classes" in data:
            data = data["classes"]
        if isinstance(data, dict):
            return {int(k): str(v) for k, v in data.items()}
        return {int(c["id"]): str(c.get("name", c.get("class", f"class_{c['id']}"))) for c in data}
    except (OSError, ValueError, TypeError, KeyError) as e:
        raise InputError(f"{path}: cannot read class names ({e}).") from None


def find_class_names(folders: Sequence[Path], filenames: Sequence[str]) -> dict[int, str]:
    for folder in folders:
        for name in filenames:
            if (folder / name).is_file():
                return read_class_names(folder / name)
    return {}


def check_same_size(arrays: Sequence[np.ndarray], files: Sequence[Path], reference: tuple[int, int]) -> None:
    for a, f in zip(arrays, files):
        if a.shape[:2] != reference:
            raise InputError(
                f"{f}: image size {a.shape[1]}x{a.shape[0]} differs from {reference[1]}x{reference[0]}, the size of the first frame."
            )


# ---------------------------------------------------------------------------------------------
# Replica
# ---------------------------------------------------------------------------------------------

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
    )  # integer sort: frame 10 after frame 9 (REFERENCE.md)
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
    # coordinates; our K is continuous with pixel centres at +0.5 (semal_plugin.rays), so the same
    # rays need cx = W/2, cy = H/2.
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
