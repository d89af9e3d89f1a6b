"""Helpers the scene loaders share: threaded decoding, image reading with clear errors, integer
frame sorting, the every-k split, the raw-id remap and class-name files."""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from ..errors import InputError
from .scene import VOID

T = TypeVar("T")
R = TypeVar("R")


def cache_root() -> Path:
    """Where semal-plugin caches what it computes once (the built-in rooms, SEEDS regions):
    $SEMAL_PLUGIN_CACHE, or ~/.cache/semal-plugin."""
    root = os.environ.get("SEMAL_PLUGIN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "semal-plugin"


def parallel_map(fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
    """Decode files on a few threads (cv2 releases the GIL); exceptions propagate in order."""
    items = list(items)
    if len(items) < 4:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=4) as pool:
        return list(pool.map(fn, items))


@contextlib.contextmanager
def _opencv_silent():
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def read_image(path: Path, flags: int) -> np.ndarray:
    """cv2.imdecode of `path` with `flags`; InputError naming the file when missing or undecodable."""
    if not path.is_file():
        raise InputError(f"{path}: file not found.")
    data = np.fromfile(path, dtype=np.uint8)  # fromfile + imdecode also handles non-ASCII paths
    with _opencv_silent():  # OpenCV logs its own line for a corrupt file; the InputError below says it
        image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise InputError(f"{path}: cannot decode the image (corrupt or not an image file).")
    return image


def read_rgb(path: Path) -> np.ndarray:
    """[H, W, 3] uint8 RGB (alpha dropped, 16-bit scaled down, grey expanded)."""
    image = read_image(path, cv2.IMREAD_UNCHANGED)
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
    image = read_image(path, cv2.IMREAD_UNCHANGED)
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
    """Semantic-NeRF's split: train = positions 0, s, 2s, ...; test = train + offset where that
    frame exists. `test_offset=None` gives no test frames."""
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
    values) -> -1. Works when no void pixel exists (Semantic-NeRF's loader assumes one does)."""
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
            names = {int(k): v for k, v in data.items()}
        else:
            names = {int(c["id"]): c.get("name", c.get("class", f"class_{c['id']}")) for c in data}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
        raise InputError(f"{path}: cannot read class names ({e}).") from None
    if not names:
        raise InputError(f"{path}: names no class (expected {{\"id\": \"name\"}} entries).")
    for i, name in names.items():
        if not isinstance(name, str) or not name.strip():
            raise InputError(f"{path}: the name of class {i} must be a non-empty string, got {json.dumps(name)}.")
    return names


def label_free_classes(names: dict[int, str], problem: str) -> tuple[list[int], list[str]]:
    """The classes of a scene without labels (a person labels it): every entry of its class-name
    file, in ascending id order. `problem` says why there are no labels, for the error."""
    if not names:
        raise InputError(f'{problem}, so its classes must come from --classes classes.json ({{"id": "name"}}).')
    ids = sorted(names)
    return ids, [names[i] for i in ids]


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
                f"{f}: image size {a.shape[1]}x{a.shape[0]} differs from {reference[1]}x{reference[0]}, the size of the scene's other frames."
            )


def modal_size(arrays: Sequence[np.ndarray]) -> tuple[int, int]:
    """The (H, W) most frames have: the reference that odd frames are blamed against."""
    sizes = [a.shape[:2] for a in arrays]
    return max(set(sizes), key=lambda s: (sizes.count(s), -sizes.index(s)))


def check_depth_dtype(arrays: Sequence[np.ndarray], files: Sequence[Path], required=np.uint16) -> None:
    """Depth frames of one scene share one encoding (`required`, e.g. 16-bit millimetres, or the
    first frame's when None): a lone 8-bit frame would silently mix units."""
    want = np.dtype(required) if required is not None else arrays[0].dtype
    for a, f in zip(arrays, files):
        if a.dtype != want:
            bits = {np.dtype(np.uint8): "8-bit", np.dtype(np.uint16): "16-bit"}
            raise InputError(
                f"{f}: depth is {bits.get(a.dtype, str(a.dtype))} but must be {bits.get(want, str(want))} like the scene's other depth frames."
            )


def check_rigid(pose: np.ndarray, where: str, tol: float = 1e-3) -> None:
    """A camera-to-world pose must be a finite rigid transform: orthonormal rotation with det +1,
    last row 0 0 0 1. `where` names the file and frame (or line)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InputError(f"{where}: the pose is not a finite 4x4 matrix.")
    R = pose[:3, :3]
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > tol:
        problem = f"its last row is {' '.join(f'{v:g}' for v in pose[3])}, not 0 0 0 1"
    elif np.abs(R.T @ R - np.eye(3)).max() > tol:
        problem = "its rotation is not orthonormal"
    elif abs(np.linalg.det(R) - 1.0) > tol:
        problem = f"its rotation has determinant {np.linalg.det(R):.3g}, not 1"
    else:
        return
    raise InputError(f"{where}: the pose is not a rigid camera-to-world transform ({problem}).")
