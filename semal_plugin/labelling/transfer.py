"""Labels in and out for other tools (CVAT, Label Studio, GIMP, a script): `semal-plugin label
export` and `semal-plugin label import` (formats in docs/labelling.md#label-export-and-import).

Export folder (default <run>/label-export/<step>/):

    manifest.json            step, image size, classes, frames, the encoding expected back
    images/<name>.png        the training frame at the run's working size (RGB)
    masks/<name>.png         uint8: 255 = a pixel of a region to label, 0 = not asked for
    regions/<name>.png       uint16: 0 = not asked for, i = the frame's i-th region (manifest order)
    labelmap.txt             CVAT's segmentation-mask label map (background = void)

Label PNGs back, one per frame, named <name>.png (also found in a SegmentationClass/ subfolder,
CVAT's layout), at the working size: single-channel 8 or 16 bit with 0 = void / skip and
c + 1 = class c; or RGB(A) with the manifest's class colours and black = void / skip. Only pixels
of the step's regions are taken; an imported frame's regions are then labelled.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_write_bytes, atomic_write_json
from ..errors import InputError
from ..scene.io import read_image
from .session import Labelling, frame_index

FORMAT = "semal-plugin-labels"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def manifest(lab: Labelling) -> dict:
    s = lab.labeller
    w, h = lab.scene.image_size
    frames = []
    for t in s.frames:
        name = lab.frame_names[t]
        ids = np.unique(s.region_map(t)[s.region_map(t) >= 0])
        frames.append({"frame": t, "name": name, "image": f"images/{name}.png", "mask": f"masks/{name}.png",
                       "regions": f"regions/{name}.png", "labels": f"{name}.png", "region_ids": [int(i) for i in ids]})
    classes = [c | {"value": c["index"] + 1} for c in lab.classes()]
    return {
        "format": FORMAT,
        "version": 1,
        "run": str(lab.run.path),
        "step": lab.step,
        "image_size": [w, h],
        "encoding": {
            "file": "<labels folder>/<name>.png (or <labels folder>/SegmentationClass/<name>.png), one per frame, "
            f"{w}x{h} pixels",
            "single_channel": "8- or 16-bit PNG: 0 = void / skip, value = class index + 1 (the classes' 'value')",
            "colour": "RGB(A) PNG: the classes' 'colour', black (0, 0, 0) = void / skip",
            "taken": "only pixels where masks/<name>.png is 255; an imported frame's regions count as labelled",
        },
        "classes": classes,
        "frames": frames,
    }


def _check_export_folder(out: Path, man: dict) -> None:
    """Refuse, before anything is written, a folder that holds files this export did not write: a
    folder may be empty, absent, or an earlier export of the same run and step (its manifest says)."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file, not a folder for the export")
    if not out.is_dir() or not any(out.iterdir()):
        return
    try:
        earlier = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        earlier = None
    if not (isinstance(earlier, dict) and earlier.get("format") == FORMAT and earlier.get("run") == man["run"] and earlier.get("step") == man["step"]):
        raise InputError(f"{out}: holds files that are not an export of this run's labelling step {man['step']}: pass a new or empty --output folder")
    for f in man["frames"]:
        for key in ("image", "mask", "regions"):
            path = out / f[key]
            if path.parent.exists() and not path.parent.is_dir():
                raise InputError(f"{path.parent}: is a file where the export writes a folder")


def export_step(lab: Labelling, output: Path | None = None) -> Path:
    out = Path(output) if output is not None else lab.run.path / "label-export" / str(lab.step)
    man = manifest(lab)
    _check_export_folder(out, man)
    s = lab.labeller
    for f in man["frames"]:
        t = f["frame"]
        rmap = s.region_map(t)
        local = np.zeros(rmap.shape, np.uint16)
        for i, r in enumerate(f["region_ids"]):
            local[rmap == r] = i + 1
        _png(out / f["image"], cv2.cvtColor(lab.image(t), cv2.COLOR_RGB2BGR))
        _png(out / f["mask"], np.where(rmap >= 0, 255, 0).astype(np.uint8))
        _png(out / f["regions"], local)
    lines = ["# label:color_rgb:parts:actions", "background:0,0,0::"]
    lines += [f"{c['name']}:{','.join(map(str, c['colour']))}::" for c in man["classes"]]
    atomic_write_bytes(out / "labelmap.txt", ("\n".join(lines) + "\n").encode())
    atomic_write_json(out / "manifest.json", man)
    return out


def _decode(lab: Labelling, path: Path, t: int) -> np.ndarray:
    """A label PNG -> [H, W] int16 (-1 void, 0..C-1) on the step's pixels of frame t; InputError
    naming the file for a wrong size, a value or colour that is no class."""
    w, h = lab.scene.image_size
    a = read_image(path, cv2.IMREAD_UNCHANGED)  # a folder named .png or an undecodable file: its sentence
    with open(path, "rb") as f:
        if f.read(len(PNG_SIGNATURE)) != PNG_SIGNATURE:  # a JPEG renamed .png: lossy values would become classes
            raise InputError(f"{path}: is not a PNG file (label images must be lossless PNGs)")
    if a.shape[:2] != (h, w):
        raise InputError(f"{path}: the label image is {a.shape[1]}x{a.shape[0]} but the run's frames are {w}x{h} (see manifest.json)")
    C = lab.scene.num_classes
    pix = lab.labeller.pixels[t]
    if a.ndim == 2 and a.dtype in (np.uint8, np.uint16):
        v = a.ravel()[pix].astype(np.int64)
        bad = np.flatnonzero(v > C)
        values = v - 1
    elif a.ndim == 3 and a.shape[2] in (3, 4) and a.dtype == np.uint8:
        rgb = cv2.cvtColor(a[..., :3], cv2.COLOR_BGR2RGB).reshape(-1, 3)[pix].astype(np.int64)
        key = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
        lut = {0: -1} | {(c[0] << 16) | (c[1] << 8) | c[2]: i for i, c in enumerate(c["colour"] for c in lab.classes())}
        values = np.array([lut.get(int(k), -9) for k in key], np.int64) if key.size else key
        bad = np.flatnonzero(values == -9)
        if bad.size:
            y, x = divmod(int(pix[bad[0]]), w)
            raise InputError(f"{path}: colour {tuple(int(c) for c in rgb[bad[0]])} at pixel ({x}, {y}) is no class colour of manifest.json (black = void)")
    else:
        raise InputError(f"{path}: a label image must be single-channel 8/16-bit or RGB(A) 8-bit, got shape {a.shape} {a.dtype}")
    if bad.size:
        y, x = divmod(int(pix[bad[0]]), w)
        raise InputError(f"{path}: value {int(v[bad[0]])} at pixel ({x}, {y}) is no class: the run has {C} classes (values 1..{C}, 0 = void / skip)")
    out = np.full(h * w, -2, np.int16)
    out[pix] = values
    return out.reshape(h, w)


def import_step(lab: Labelling, folder: Path) -> dict:
    """Validate every label PNG in `folder` for the step, then record them all (nothing is written
    when one is bad). Returns what was taken and what is missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of label PNGs")
    files: dict[str, Path] = {}
    for sub in (folder, folder / "SegmentationClass"):
        for p in sorted(sub.glob("*.png")) if sub.is_dir() else ():
            if p.stem in files:
                raise InputError(f"{p}: frame {p.stem} has labels in {files[p.stem]} too: keep one of the two files")
            files[p.stem] = p
    index, s = frame_index(lab), lab.labeller
    taken, ignored = {}, []
    for stem, path in sorted(files.items()):
        t = index.get(stem)
        if t is None:
            ignored.append(path.name)
        elif t not in s.pixels:
            raise InputError(
                f"{path}: frame {stem} has no regions to label in step {lab.step} (labels for regions that were not selected are not taken)"
            )
        else:
            taken[t] = path
    if not taken:
        example = lab.frame_names[s.frames[0]]
        raise InputError(f"{folder}: no label PNG names a frame of labelling step {lab.step} (expected files such as {example}.png; see manifest.json)")
    maps = {t: _decode(lab, path, t) for t, path in taken.items()}
    s.record(maps)
    missing = [lab.frame_names[t] for t in s.frames if t not in taken]
    c = s.counts()
    return {"frames": [lab.frame_names[t] for t in sorted(taken)], "missing": missing, "ignored": ignored,
            "labelled": c["labelled"], "total": c["total"]}
