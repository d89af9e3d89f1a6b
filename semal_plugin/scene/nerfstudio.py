"""nerfstudio `transforms.json` scenes with semantic label images.

Cameras (nerfstudio's data conventions): intrinsics `fl_x, fl_y, cx, cy, w, h` at the top level or per
frame (per frame wins); `camera_model` PINHOLE/SIMPLE_PINHOLE, or OPENCV with `k1, k2, (k3,) p1, p2`,
which is undistorted on load (colour bilinear, labels/depth nearest) so the scene is pinhole with
the same K. nerfstudio's K already puts pixel centres at +0.5, as ours does. `transform_matrix` is
camera-to-world in the OpenGL convention (y up, looking down -z); we flip the camera y and z axes:
c2w_cv = c2w_gl @ diag(1, -1, -1, 1). Optional `depth_file_path` (z-depth; value times
`depth_unit_scale_factor`, default 1e-3, i.e. millimetres) and `mask_path` (0 = ignore: void).

Semantics (our documented choice; nerfstudio has no standard key): each frame's label PNG is
`frames[].semantic_path` (relative to the json); without that key the loader falls back to
`semantics/<stem of file_path>.png` beside the json. Pixel values are raw class ids and `void_id`
(default 0) is void. Class names come from `panoptic_classes.json` beside the json (the Sitcoms3D
layout `{"thing": [...], "stuff": [...]}`: raw id v is named `thing[v]`, or `stuff[v]` when there is
no thing list), else from a `classes.json` ({"id": "name"} or [{"id", "name"}]), else "class_<id>";
`classes_file` overrides both. With `labels_optional`, a scene without any semantics (no frame has
`semantic_path` and there is no `semantics/` folder) loads with every pixel void and every class of
the class-name file (void_id left out): a person labels it.

Split: the json's `train_filenames` / `test_filenames` when both are present (nerfstudio's own
keys); otherwise frames are sorted by file path (integers numerically) and split like Replica:
train = every `train_stride`-th frame, test = train + `test_offset`.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .io import (
    check_depth_dtype,
    check_rigid,
    check_same_size,
    natural_key,
    parallel_map,
    read_class_names,
    read_rgb,
    read_single,
    label_free_classes,
    modal_size,
    remap_labels,
    split_every,
)
from .scene import VOID, Scene

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
_PINHOLE = {"PINHOLE", "SIMPLE_PINHOLE"}
# The schema this loader reads, checked in one place (validate_transforms) before anything is loaded.
_POSITIVE = ("fl_x", "fl_y", "w", "h", "depth_unit_scale_factor")
_NUMBERS = ("cx", "cy", "k1", "k2", "k3", "k4", "p1", "p2") + _POSITIVE
_PATHS = ("file_path", "semantic_path", "mask_path", "depth_file_path")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def validate_transforms(meta, json_file: Path) -> list[dict]:
    """The frames of a transforms.json after checking every key this loader reads: types, positive
    focal lengths and sizes, 4x4 finite rigid transform matrices. One InputError names the key."""
    if not isinstance(meta, dict):
        raise InputError(f"{json_file}: not a nerfstudio transforms file (the top level is not an object).")
    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{json_file}: 'frames' must be a non-empty list of frame objects.")

    def check(obj: dict, where: str) -> None:
        for key in _NUMBERS:
            if key in obj and not _is_number(obj[key]):
                raise InputError(f"{json_file}: {where}'{key}' must be a number, got {obj[key]!r}.")
            if key in _POSITIVE and key in obj and obj[key] <= 0:
                raise InputError(f"{json_file}: {where}'{key}' must be positive, got {obj[key]!r}.")
        if "camera_model" in obj and not isinstance(obj["camera_model"], str):
            raise InputError(f"{json_file}: {where}'camera_model' must be a string, got {obj['camera_model']!r}.")

    check(meta, "")
    for key in ("train_filenames", "test_filenames"):
        if key in meta and not (isinstance(meta[key], list) and all(isinstance(f, str) for f in meta[key])):
            raise InputError(f"{json_file}: '{key}' must be a list of file paths.")
    for k, fr in enumerate(frames):
        if not isinstance(fr, dict):
            raise InputError(f"{json_file}: frame {k} is not an object, got {fr!r}.")
        for key in _PATHS:
            if key in fr and not isinstance(fr[key], str):
                raise InputError(f"{json_file}: frame {k}'s '{key}' must be a file path string, got {fr[key]!r}.")
        if "file_path" not in fr or "transform_matrix" not in fr:
            raise InputError(f"{json_file}: frame {k} needs file_path and transform_matrix.")
        name = f"frame {k} ({fr['file_path']}): "
        check(fr, name)
        m = fr["transform_matrix"]
        if not (isinstance(m, list) and len(m) == 4 and all(isinstance(r, list) and len(r) == 4 and all(map(_is_number, r)) for r in m)):
            raise InputError(f"{json_file}: {name}'transform_matrix' must be 4 rows of 4 finite numbers.")
        check_rigid(np.asarray(m, dtype=np.float64), f"{json_file}: {name}transform_matrix")
    return frames


def _class_names(folder: Path) -> dict[int, str]:
    panoptic = folder / "panoptic_classes.json"
    if panoptic.is_file():
        try:
            data = json.loads(panoptic.read_text())
            names = data.get("thing") or data.get("stuff")
            return {i: str(n) for i, n in enumerate(names)}
        except (OSError, ValueError, TypeError, AttributeError) as e:
            raise InputError(f"{panoptic}: cannot read class names ({e}).") from None
    if (folder / "classes.json").is_file():
        return read_class_names(folder / "classes.json")
    return {}


def _camera(
    meta: dict, frame: dict, json_file: Path, image_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray | None]:
    """K (continuous convention) for the frame's native size and OpenCV distortion or None."""

    def get(key: str, default=None):
        return frame.get(key, meta.get(key, default))

    h, w = image_size
    fx = get("fl_x")
    if fx is None:
        raise InputError(f"{json_file}: frame {frame.get('file_path')} has no fl_x (focal length).")
    fy = get("fl_y", fx)
    # Intrinsics refer to (w, h); the image on disk may be a downscaled copy: scale K with it.
    sx, sy = w / float(get("w", w)), h / float(get("h", h))
    cx, cy = get("cx", w / 2 / sx) * sx, get("cy", h / 2 / sy) * sy
    K = np.array([[fx * sx, 0.0, cx], [0.0, fy * sy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)
    model = str(get("camera_model", "OPENCV")).upper()
    dist = np.array([get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")], dtype=np.float64)
    if model in _PINHOLE or (model == "OPENCV" and not dist.any()):
        return K, None
    if model != "OPENCV" or get("k4", 0.0):
        raise InputError(f"{json_file}: camera_model {model} is not supported (use PINHOLE or OPENCV).")
    return K, dist


def _undistort_maps(K: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    K_int = K.copy()  # OpenCV's K has pixel centres at integers
    K_int[0, 2] -= 0.5
    K_int[1, 2] -= 0.5
    return cv2.initUndistortRectifyMap(K_int, dist, None, K_int, (size[1], size[0]), cv2.CV_32FC1)


def load_nerfstudio(
    path: Path,
    train_stride: int = 5,
    test_offset: int | None = 2,
    void_id: int | None = 0,
    width: int | None = None,
    height: int | None = None,
    near: float | None = None,
    far: float | None = None,
    classes_file: Path | None = None,
    labels_optional: bool = False,
    depth: bool = True,
) -> Scene:
    """Load `path` (a folder with transforms.json, or the json itself). With `depth=False` every
    frame's depth_file_path is ignored, as if the capture had none (so `far` is 10). `width`/`height` set a
    working size (K scaled); `far` defaults to 1.25 x the largest depth, or 10 without depth, and
    `near` to far / 100 (Replica's 0.1 / 10)."""
    path = Path(path)
    json_file = path / "transforms.json" if path.is_dir() else path
    if not json_file.is_file():
        raise InputError(f"{json_file}: file not found.")
    root = json_file.parent
    try:
        meta = json.loads(json_file.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{json_file}: not a nerfstudio transforms file ({e}).") from None
    if not depth and isinstance(meta, dict) and isinstance(meta.get("frames"), list):
        meta = meta | {"frames": [{k: v for k, v in fr.items() if k != "depth_file_path"} if isinstance(fr, dict) else fr
                                  for fr in meta["frames"]]}
    frames = list(validate_transforms(meta, json_file))
    frames.sort(key=lambda fr: natural_key(str(fr["file_path"])))

    def rel(p: str) -> str:
        return Path(p).as_posix().removeprefix("./")

    if "train_filenames" in meta and "test_filenames" in meta:
        by_name = {rel(fr["file_path"]): k for k, fr in enumerate(frames)}
        try:
            train_pos = np.array([by_name[rel(f)] for f in meta["train_filenames"]], dtype=np.int64)
            test_pos = np.array([by_name[rel(f)] for f in meta["test_filenames"]], dtype=np.int64)
        except KeyError as e:
            raise InputError(f"{json_file}: split file {e} is not among the frames.") from None
    else:
        train_pos, test_pos = split_every(len(frames), train_stride, test_offset)
    chosen = np.union1d(train_pos, test_pos)
    frames = [frames[k] for k in chosen]
    index = {k: j for j, k in enumerate(chosen)}

    with_depth = ["depth_file_path" in fr for fr in frames]
    if any(with_depth) and not all(with_depth):
        missing = frames[with_depth.index(False)]["file_path"]
        raise InputError(f"{json_file}: frame {missing} has no depth_file_path while other frames do.")
    depth_scale = float(meta.get("depth_unit_scale_factor", 1e-3))
    has_labels = not labels_optional or (root / "semantics").is_dir() or any("semantic_path" in fr for fr in frames)

    def semantic_file(fr: dict) -> Path:
        if "semantic_path" in fr:
            return root / fr["semantic_path"]
        return root / "semantics" / (Path(fr["file_path"]).stem + ".png")

    poses = [np.asarray(fr["transform_matrix"], dtype=np.float64) @ GL_TO_CV for fr in frames]  # validated

    def load(fr: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.dtype | None]:
        rgb_file = root / fr["file_path"]
        rgb = read_rgb(rgb_file)
        size = rgb.shape[:2]
        if has_labels:
            sem_file = semantic_file(fr)
            raw = read_single(sem_file, "semantic labels").astype(np.int32)
            check_same_size([raw], [sem_file], size)
        else:
            raw = np.full(size, VOID, np.int32)
        if "mask_path" in fr:
            mask_file = root / fr["mask_path"]
            mask = read_single(mask_file, "mask")
            check_same_size([mask], [mask_file], size)
            raw[mask == 0] = VOID
        depth, encoding = None, None
        if "depth_file_path" in fr:
            depth = read_single(root / fr["depth_file_path"], "depth")
            encoding = depth.dtype
            depth = depth.astype(np.float32) * depth_scale
            if depth.shape != size:  # depth sensors often record at a lower resolution
                depth = cv2.resize(depth, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
        K, dist = _camera(meta, fr, json_file, size)
        if dist is not None:
            mx, my = _undistort_maps(K, dist, size)
            rgb = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            raw = cv2.remap(raw, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=VOID)
            if depth is not None:
                depth = cv2.remap(depth, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if width is not None and height is not None and (width, height) != (size[1], size[0]):
            area = cv2.INTER_AREA if width < size[1] else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (width, height), interpolation=area)
            raw = cv2.resize(raw, (width, height), interpolation=cv2.INTER_NEAREST)
            if depth is not None:
                depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
            K = K.copy()
            K[0] *= width / size[1]
            K[1] *= height / size[0]
        return rgb, raw, depth, K, encoding

    loaded = parallel_map(load, frames)
    if with_depth[0]:  # one encoding for every depth frame: the scale factor applies to all
        check_depth_dtype([np.zeros(0, x[4]) for x in loaded], [root / fr["depth_file_path"] for fr in frames], required=None)
    rgb_files = [root / fr["file_path"] for fr in frames]
    check_same_size([x[0] for x in loaded], rgb_files, modal_size([x[0] for x in loaded]))
    images = np.stack([x[0] for x in loaded])
    raw = np.stack([x[1] for x in loaded])
    depths = np.stack([x[2] for x in loaded]) if with_depth[0] else None
    intrinsics = np.stack([x[3] for x in loaded])
    del loaded

    names = read_class_names(Path(classes_file)) if classes_file is not None else _class_names(root)
    if has_labels:
        labels, class_ids, class_names = remap_labels(raw, names, () if void_id is None else (void_id,), str(json_file))
    else:
        names = {i: n for i, n in names.items() if i != void_id}
        class_ids, class_names = label_free_classes(names, f"{json_file}: no frame has semantics (no semantic_path, no semantics/ folder)")
        labels = raw.astype(np.int16)
    if far is None:
        valid = depths[depths > 0] if depths is not None else np.zeros(0)
        far = 1.25 * float(valid.max()) if valid.size else 10.0
    if near is None:
        near = far / 100.0
    return Scene(
        name=root.name or "nerfstudio",
        images=images,
        poses=np.stack(poses),
        intrinsics=intrinsics,
        labels=labels,
        class_names=class_names,
        class_ids=class_ids,
        train_ids=np.array([index[k] for k in train_pos]),
        test_ids=np.array([index[k] for k in test_pos]),
        depths=depths,
        near=near,
        far=far,
        frame_names=[Path(fr["file_path"]).stem for fr in frames],
    )
