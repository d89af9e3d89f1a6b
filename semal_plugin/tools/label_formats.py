"""The layouts `export labels` writes (docs/labelled-scene.md#formats): each format's files per
frame and per scene, in the scene's own raw class ids, so the folder loads back as a scene."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_write_json
from ..errors import InputError
from ..scene import Scene
from .export import class_palette

FORMATS = ("replica", "scannet", "nerfstudio", "png")
NATIVE_FORMAT = {"synthetic": "replica", "replica": "replica", "scannet": "scannet", "nerfstudio": "nerfstudio"}
RAW_VOID = 0  # the raw id of void in every layout we write (Replica's, ScanNet's, our nerfstudio loader's default)
PNG_VOID = 255  # `png` format: class index per pixel, 255 = void (at most 255 classes)
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # nerfstudio's camera axes (semal_plugin.scene.nerfstudio)


@dataclass
class Frame:
    """One exported frame at the scene's own size."""

    name: str  # file stem in the export
    number: int | None  # the integer the Replica / ScanNet layouts name it by
    pose: np.ndarray
    K: np.ndarray
    image: np.ndarray | None  # [H, W, 3] uint8; None: a novel view (rendered colour is written)
    depth: np.ndarray | None  # sensor depth, metres
    truth: np.ndarray | None  # the scene's labels (0..C-1, -1 void) where it has them
    train_index: int | None  # position among the training frames (their regions and given labels)
    split: str  # train, test or view


def frame_number(name: str) -> int | None:
    m = re.fullmatch(r"(?:rgb_)?(\d+)", name)
    return int(m.group(1)) if m else None


def write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image[..., ::-1] if image.ndim == 3 else image)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())


def depth_mm(depth: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.nan_to_num(depth) * 1000.0), 0, 65535).astype(np.uint16)


class Writer:
    """Writes the frames of one format under `root`; `finish` writes the per-scene files."""

    def __init__(self, fmt: str, root: Path, scene: Scene):
        self.fmt, self.root, self.scene = fmt, root, scene
        self.raw = np.asarray(scene.class_ids, np.int64)
        self.frames: list[tuple[Frame, bool]] = []  # (frame, written with depth)

    def raw_map(self, labels: np.ndarray) -> np.ndarray:
        """Class indices -> the scene's raw ids (void -> RAW_VOID), uint8 where they fit."""
        raw = np.where(labels >= 0, self.raw[np.clip(labels, 0, None)], RAW_VOID)
        return raw.astype(np.uint8 if self.raw.max(initial=0) < 256 else np.uint16)

    def write(self, f: Frame, labels: np.ndarray, rgb: np.ndarray, depth: np.ndarray | None) -> None:
        r = self.root
        if self.fmt == "replica":
            seq = r / "Sequence_1"
            write_png(seq / "rgb" / f"rgb_{f.number}.png", rgb)
            write_png(seq / "semantic_class" / f"semantic_class_{f.number}.png", self.raw_map(labels))
            if depth is not None:
                write_png(seq / "depth" / f"depth_{f.number}.png", depth_mm(depth))
        elif self.fmt == "scannet":
            write_png(r / "color" / f"{f.number}.png", rgb)
            write_png(r / "label-filt" / f"{f.number}.png", self.raw_map(labels).astype(np.uint16))
            (r / "pose").mkdir(parents=True, exist_ok=True)
            np.savetxt(r / "pose" / f"{f.number}.txt", f.pose, fmt="%.10f")
            if depth is not None:
                write_png(r / "depth" / f"{f.number}.png", depth_mm(depth))
        elif self.fmt == "nerfstudio":
            write_png(r / "images" / f"{f.name}.png", rgb)
            write_png(r / "semantics" / f"{f.name}.png", self.raw_map(labels))
            if depth is not None:
                write_png(r / "depth" / f"{f.name}.png", depth_mm(depth))
        else:
            index = np.where(labels >= 0, labels, PNG_VOID).astype(np.uint8)
            write_png(r / "labels" / f"{f.name}.png", index)
            palette = class_palette(self.scene.num_classes)
            write_png(r / "colour" / f"{f.name}.png", np.where((labels >= 0)[..., None], palette[np.clip(labels, 0, None)], 0).astype(np.uint8))
        self.frames.append((f, depth is not None))

    def finish(self) -> None:
        r, names = self.root, {int(i): n for i, n in zip(self.raw, self.scene.class_names)}
        frames = [f for f, _ in self.frames]
        if self.fmt == "replica":
            last = max(f.number for f in frames)
            traj = np.full((last + 1, 4, 4), np.nan)  # lines of frames not exported: no pose
            for f in frames:
                traj[f.number] = f.pose
            np.savetxt(r / "Sequence_1" / "traj_w_c.txt", traj.reshape(-1, 16), fmt="%.10f")
            atomic_write_json(r / "Sequence_1" / "classes.json", {str(i): n for i, n in names.items()})
        elif self.fmt == "scannet":
            (r / "intrinsic").mkdir(parents=True, exist_ok=True)
            K = np.eye(4)
            K[:3, :3] = frames[0].K
            K[0, 2] -= 0.5  # ScanNet's K puts pixel centres at integers (ours at +0.5)
            K[1, 2] -= 0.5
            np.savetxt(r / "intrinsic" / "intrinsic_color.txt", K, fmt="%.10f")
        elif self.fmt == "nerfstudio":
            h, w = self.scene.image_size[::-1]
            entries = []
            for f, has_depth in self.frames:
                e = {"file_path": f"images/{f.name}.png", "semantic_path": f"semantics/{f.name}.png",
                     "transform_matrix": (f.pose @ GL_FROM_CV).tolist(),
                     "fl_x": float(f.K[0, 0]), "fl_y": float(f.K[1, 1]), "cx": float(f.K[0, 2]), "cy": float(f.K[1, 2]), "w": w, "h": h}
                if has_depth:
                    e["depth_file_path"] = f"depth/{f.name}.png"
                entries.append(e)
            split = {s: [f"images/{f.name}.png" for f in frames if f.split == s] for s in ("train", "test")}
            doc = {"camera_model": "PINHOLE", "frames": entries}
            if split["train"] and split["test"]:
                doc |= {"train_filenames": split["train"], "test_filenames": split["test"]}
            atomic_write_json(r / "transforms.json", doc)
            stuff = [names.get(i, "void" if i == RAW_VOID else f"class_{i}") for i in range(int(self.raw.max()) + 1)]
            atomic_write_json(r / "panoptic_classes.json", {"stuff": stuff})


def check_format(fmt: str, scene: Scene, frames: list[Frame], kind: str) -> None:
    if fmt in ("replica", "scannet"):
        bad = next((f.name for f in frames if f.number is None), None)
        if bad is not None:
            raise InputError(f"--format {fmt} names frames by number, but frame '{bad}' of this {kind} scene has none: "
                             "use --format nerfstudio or png")
    if RAW_VOID in scene.class_ids and fmt != "png":
        raise InputError(f"--format {fmt} writes void as raw id {RAW_VOID}, which this scene uses for the class "
                         f"'{scene.class_names[scene.class_ids.index(RAW_VOID)]}': use --format png")
    if fmt == "png" and scene.num_classes > PNG_VOID:
        raise InputError(f"--format png holds at most {PNG_VOID} classes in 8 bits, this scene has {scene.num_classes}")
