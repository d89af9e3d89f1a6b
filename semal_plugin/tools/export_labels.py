"""`semal-plugin export labels`: the labelled scene a run hands back (docs/labelled-scene.md).

Semantic-NeRF's label propagation: round k's field renders every chosen frame at the scene's own
resolution (the field is continuous, so nothing is upsampled from the working size), and its
argmax labels every pixel no one labelled. Where the annotator (a person, or the ground truth of a
simulated run) labelled a pixel, that label wins: the regions in round k's pool, mapped from the
working size to the scene's size by nearest neighbour, keep what was given (void included).

Written, into a new folder (a folder that holds anything is refused, so a user's labels are never
overwritten; the export is assembled in a temporary sibling and renamed when complete):

- the class maps in the scene's own format and raw ids (label_formats.FORMATS), so the folder loads back as a
  scene (`--data replica|scannet|nerfstudio --data-path OUT`) or drops in beside the original;
- confidence/<frame>.png: uint8, 255 x (1 - entropy / log C) (or the top softmax), 255 where given;
- legend.json: classes (id, raw id, name, colour), per frame how many pixels were given, given void
  and predicted, and, where the scene has labels, how the exported labels agree with them;
- review.json: the frames and the unlabelled regions the field is least sure of;
- map/mesh.ply (TSDF fusion coloured by class), map/points.ply (a `class` property per point).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import open3d as o3d
import torch

from ..atomic import atomic_write_json
from ..errors import InputError
from ..field import FieldModel
from ..geometry.fusion import SemanticTSDF, class_point_cloud, labelled_points
from ..geometry.rays import frame_rays, to_tensors
from ..loop.config import working_size
from ..loop.metrics import SegmentationMetrics, confusion_matrix
from ..loop.oracle import NOT_LABELLED
from ..loop.rundir import open_run
from ..scene import Scene
from ..scene.io import check_rigid
from ..scene.replica import read_traj
from ..scene.scene import VOID
from .export import class_palette
from .label_formats import NATIVE_FORMAT, PNG_VOID, RAW_VOID, Frame, Writer, check_format, frame_number, write_png

Format = Literal["auto", "replica", "scannet", "nerfstudio", "png"]
Confidence = Literal["entropy", "softmax"]
REVIEW_FRAMES, REVIEW_REGIONS = 20, 50
DEFAULT_MAP_POINTS = 2_000_000


def compose(logits: torch.Tensor, given: np.ndarray, confidence: Confidence) -> tuple[np.ndarray, np.ndarray]:
    """(labels [H, W] int16: given where given, else the field's argmax; confidence [H, W] uint8).
    logits: [H*W, C] for the frame, row-major; given: [H, W], -2 where nothing was given."""
    h, w = given.shape
    probs = torch.softmax(logits.float(), -1)
    if confidence == "softmax":
        conf = probs.max(-1).values
    else:  # 1 - H / log C, the entropy of paper Eq. 4 normalised to [0, 1]
        ent = -(probs * torch.log(probs.clamp_min(1e-12))).sum(-1)
        conf = 1.0 - ent / math.log(max(logits.shape[-1], 2))
    pred = logits.argmax(-1).cpu().numpy().astype(np.int16)
    conf = np.round(conf.clamp(0, 1).cpu().numpy() * 255).astype(np.uint8)
    pred, conf = pred.reshape(h, w), conf.reshape(h, w)
    has = given != NOT_LABELLED
    return np.where(has, given, pred).astype(np.int16), np.where(has, 255, conf).astype(np.uint8)


def read_trajectory(path: Path) -> np.ndarray:
    """[N, 4, 4] camera-to-world poses (OpenCV axes), one flattened 4x4 per line as in Replica's
    traj_w_c.txt; every line must be a rigid transform."""
    path = Path(path)
    poses = read_traj(path)
    for i, pose in enumerate(poses):
        check_rigid(pose, f"{path}, line {i + 1}")
    return poses


def _new_folder(out: Path) -> None:
    if out.is_file() or (out.exists() and not out.is_dir()):
        raise InputError(f"{out}: --output is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise InputError(f"{out}: the folder already holds files; export labels writes only into a new or empty "
                         "folder (it never overwrites labels): pass another --output")


def default_labels_dir(run_dir: Path, k: int, fmt: str) -> Path:
    return Path(run_dir) / "labels-export" / f"round{k}-{fmt}"


def _latest_field_round(run) -> int:
    rounds = run.run.path / "rounds"
    have = sorted(int(p.name) for p in rounds.iterdir() if p.name.isdigit() and (p / "field.ckpt").is_file()) if rounds.is_dir() else []
    if not have:
        raise InputError(f"{rounds}: no round has a trained field (<k>/field.ckpt) yet")
    return have[-1]


def export_labels(
    run_dir: Path,
    round: int | None = None,
    fmt: Format = "auto",
    frames: str = "all",
    out_dir: Path | None = None,
    confidence: Confidence = "entropy",
    fuse: bool = True,
    voxel: float | None = None,
    device: str = "auto",
    progress: bool = True,
) -> tuple[Path, dict]:
    """Export round `round`'s labelled scene (default: the latest round with a field); `frames`:
    train, test, all, or a trajectory file (novel views). Returns (the folder, legend.json's content)."""
    run = open_run(run_dir, device=device)
    k = _latest_field_round(run) if round is None else round
    config = run.config
    fmt = NATIVE_FORMAT[config.data] if fmt == "auto" else fmt
    scene = run.source_scene  # the export renders at the scene's own size; the working scene is never loaded
    if voxel is not None and not (math.isfinite(voxel) and voxel > 0):
        raise InputError(f"--voxel must be a positive size in scene units, got {voxel}")
    chosen, given = _frames(scene, run, k, frames)
    check_format(fmt, scene, chosen, config.data)
    regions = run.regions.maps
    size = working_size(config, scene.image_size)
    if regions.shape != (len(scene.train_ids), size[1], size[0]):
        raise InputError(
            f"{run.run.regions_path}: holds {regions.shape[0]} training frames of {regions.shape[2]}x{regions.shape[1]}, "
            f"but the scene at {config.data_path or 'the built-in room'} now gives {len(scene.train_ids)} of {size[0]}x{size[1]}: "
            "the scene moved or changed since the run"
        )
    out = default_labels_dir(run_dir, k, fmt) if out_dir is None else Path(out_dir)
    _new_folder(out)
    field: FieldModel = run.field(k)

    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        legend = _write(tmp, scene, field, chosen, given, fmt, confidence, fuse, voxel, progress)
        legend |= {"run": str(run_dir), "round": k, "format": fmt, "frames": frames}
        atomic_write_json(tmp / "legend.json", legend)
        if out.is_dir():
            out.rmdir()  # empty, checked above
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out, legend


@dataclass
class Given:
    """What the annotator gave in round k's pool, per training frame, at the scene's own size."""

    regions: np.ndarray  # [n_train, h, w] global region ids at the working size
    pooled: np.ndarray  # [R] bool, the regions of round k's pool
    labels: np.ndarray  # [n_train, H, W] the scene's labels (ground truth) or [n_train, h, w] a person's
    size: tuple[int, int]  # the scene's (W, H)

    def frame(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(region map, given labels: -2 nothing, -1 void, 0..C-1) of training frame t; the working
        size's maps are scaled by nearest neighbour, as `Scene.resized` scales labels."""
        region_map = cv2.resize(self.regions[t], self.size, interpolation=cv2.INTER_NEAREST)
        source = self.labels[t]
        if source.shape != region_map.shape:
            source = cv2.resize(source, self.size, interpolation=cv2.INTER_NEAREST)
        return region_map, np.where(self.pooled[region_map], source, NOT_LABELLED).astype(np.int16)


def _frames(scene: Scene, run, k: int, which: str) -> tuple[list[Frame], Given]:
    """The frames to export, and what was given in round k's pool (the labels round k's field was
    trained on: the ground truth of the pooled regions, or what a person gave them)."""
    pooled = (run.pool_round_of >= 0) & (run.pool_round_of <= k)
    if run.config.oracle == "person":
        from ..labelling.store import LabelStore

        labels = LabelStore(run.run, run.regions).read_all(scene.num_classes)
    else:
        labels = scene.labels[scene.train_ids]
    given = Given(run.regions.maps, pooled, labels, scene.image_size)
    if which not in ("train", "test", "all"):
        poses = read_trajectory(Path(which))
        K = scene.intrinsics[scene.train_ids[0]]
        return [Frame(f"view_{i}", i, p, K, None, None, None, None, "view") for i, p in enumerate(poses)], given
    has_truth = bool((scene.labels >= 0).any())
    ids = {"train": scene.train_ids, "test": scene.test_ids, "all": np.sort(np.r_[scene.train_ids, scene.test_ids])}[which]
    train_pos = {int(f): t for t, f in enumerate(scene.train_ids)}
    out = []
    for fid in map(int, ids):
        t, name = train_pos.get(fid), scene.frame_names[fid]
        out.append(Frame(name, frame_number(name), scene.poses[fid], scene.intrinsics[fid], scene.images[fid],
                         None if scene.depths is None else scene.depths[fid], scene.labels[fid] if has_truth else None,
                         t, "train" if t is not None else "test"))
    return out, given


def _write(root: Path, scene: Scene, field: FieldModel, frames: list[Frame], given_labels: Given, fmt: str,
           confidence: Confidence, fuse: bool, voxel: float | None, progress: bool) -> dict:
    C = scene.num_classes
    w, h = scene.image_size
    palette = class_palette(C)
    writer = Writer(fmt, root, scene)
    conf_mat = {s: np.zeros((C, C), np.int64) for s in ("train_unlabelled", "train", "test")}
    per_frame, region_rows = [], []
    tsdf = None
    if fuse:
        bounds = scene.bounds()
        voxel = float(voxel or np.linalg.norm(bounds[1] - bounds[0]) / 384.0)  # ~1.5 cm in a 5 m room
        tsdf = SemanticTSDF(voxel, scene.far, palette)
    stride = max(1, math.ceil(math.sqrt(len(frames) * w * h / DEFAULT_MAP_POINTS)))
    pts, cls = [], []
    seconds = {"render": 0.0, "fuse": 0.0}  # the rest of the export is writing files
    it = frames
    if progress:
        from rich.progress import track

        it = track(frames, description=f"rendering {len(frames)} frames at {w}x{h}")
    for f in it:
        t0 = time.perf_counter()
        o, d = frame_rays(f.K, f.pose, w, h)
        out = field.render_rays(*to_tensors(o, d, field.device))
        logits = out.logits.cpu()
        seconds["render"] += time.perf_counter() - t0
        region_map, given = (None, np.full((h, w), NOT_LABELLED, np.int16)) if f.train_index is None else given_labels.frame(f.train_index)
        labels, conf = compose(logits, given, confidence)
        has = given != NOT_LABELLED
        rendered_depth = out.depth.reshape(h, w).cpu().numpy().astype(np.float32)
        rgb = f.image
        if rgb is None:  # a novel view: the field's colour
            rgb = np.zeros((h, w, 3), np.uint8) if out.rgb is None else np.round(out.rgb.reshape(h, w, 3).clamp(0, 1).cpu().numpy() * 255).astype(np.uint8)
        # Sensor depth where the scene has it (its holes stay holes), the field's depth where not.
        depth = f.depth if f.depth is not None else rendered_depth
        writer.write(f, labels, rgb, depth if (f.depth is not None or f.image is None) else None)
        write_png(root / "confidence" / f"{f.name}.png", conf)
        n_void = int((given == VOID).sum())
        per_frame.append({"frame": f.name, "split": f.split, "given": int(has.sum()) - n_void, "given_void": n_void,
                          "predicted": int((~has).sum()),
                          "mean_confidence": round(float(conf[~has].mean()) / 255.0, 4) if (~has).any() else 1.0})
        if f.truth is not None:
            if f.split == "train":
                conf_mat["train"] += confusion_matrix(f.truth, labels, C)
                conf_mat["train_unlabelled"] += confusion_matrix(np.where(has, VOID, f.truth), labels, C)
            else:
                conf_mat["test"] += confusion_matrix(f.truth, labels, C)
        if region_map is not None:
            region_rows += _unsure_regions(f.name, region_map, conf, has)
        if tsdf is not None:
            t0 = time.perf_counter()
            tsdf.integrate(labels, depth, f.K, f.pose)
            seconds["fuse"] += time.perf_counter() - t0
        p, c = labelled_points(labels, depth, f.K, f.pose, stride)
        pts.append(p)
        cls.append(c)
    writer.finish()
    legend = {
        "classes": [{"id": i, "raw_id": int(r), "name": n, "rgb": palette[i].tolist()}
                    for i, (r, n) in enumerate(zip(scene.class_ids, scene.class_names))],
        "void_raw_id": RAW_VOID if fmt != "png" else PNG_VOID,
        "size": [w, h],
        "confidence": {"kind": confidence, "given": 255},
        "per_frame": per_frame,
    }
    agree = {}
    for s, m in conf_mat.items():
        if m.sum():
            met = SegmentationMetrics.from_confusion(m)
            agree[s] = {"accuracy": round(met.accuracy, 4), "miou": round(met.miou, 4), "pixels": int(m.sum())}
    if agree:
        legend["agreement_with_scene_labels"] = agree
    unsure = sorted(per_frame, key=lambda r: r["mean_confidence"])[:REVIEW_FRAMES]
    region_rows.sort(key=lambda r: r["mean_confidence"])
    atomic_write_json(root / "review.json", {"frames": [{"frame": r["frame"], "mean_confidence": r["mean_confidence"]} for r in unsure],
                                             "regions": region_rows[:REVIEW_REGIONS]})
    (root / "map").mkdir()
    points, point_cls = np.concatenate(pts), np.concatenate(cls)
    o3d.t.io.write_point_cloud(str(root / "map" / "points.ply"), class_point_cloud(points, point_cls, np.asarray(scene.class_ids), palette))
    legend["map"] = {"points": int(len(points)), "pixel_stride": stride}
    if tsdf is not None:
        t0 = time.perf_counter()
        mesh, vertex_cls = tsdf.mesh()
        seconds["fuse"] += time.perf_counter() - t0
        o3d.t.io.write_triangle_mesh(str(root / "map" / "mesh.ply"), mesh)
        legend["map"] |= {"voxel": voxel, "vertices": int(len(vertex_cls)),
                          "vertices_per_class": {scene.class_names[c]: int(n) for c, n in enumerate(np.bincount(vertex_cls, minlength=C)) if n}}
    # What the export cost (`bench export` reports it with the machine).
    legend["cost"] = {f"{k}_seconds": round(v, 3) for k, v in seconds.items()} | {"precision": getattr(field, "precision", "fp32")}
    return legend


def _unsure_regions(frame: str, region_map: np.ndarray, conf: np.ndarray, given: np.ndarray) -> list[dict]:
    """The unlabelled regions of a training frame with their mean confidence and pixel box."""
    free = ~given
    ids = region_map[free]
    if not ids.size:
        return []
    uniq, inv = np.unique(ids, return_inverse=True)
    n = np.bincount(inv)
    mean = np.bincount(inv, weights=conf[free].astype(np.float64)) / n / 255.0
    ys, xs = np.nonzero(free)
    box = np.stack([np.full(len(uniq), 1 << 30), np.full(len(uniq), 1 << 30), np.zeros(len(uniq), int), np.zeros(len(uniq), int)], 1)
    np.minimum.at(box[:, 0], inv, xs)
    np.minimum.at(box[:, 1], inv, ys)
    np.maximum.at(box[:, 2], inv, xs + 1)
    np.maximum.at(box[:, 3], inv, ys + 1)
    return [{"frame": frame, "region": int(r), "pixels": int(c), "mean_confidence": round(float(m), 4), "box": b.tolist()}
            for r, c, m, b in zip(uniq, n, mean, box)]


def summary(legend: dict) -> str:
    """A few lines for the terminal: where the labels came from, and their agreement with the
    scene's own labels where it has them."""
    rows = legend["per_frame"]
    given = sum(r["given"] + r["given_void"] for r in rows)
    total = given + sum(r["predicted"] for r in rows)
    lines = [f"{len(rows)} frames at {legend['size'][0]}x{legend['size'][1]}: {given / max(total, 1):.1%} of the pixels given, "
             "the rest labelled by the field"]
    for part, a in legend.get("agreement_with_scene_labels", {}).items():
        lines.append(f"  vs the scene's labels, {part.replace('_', ' ')} pixels: accuracy {a['accuracy']:.3f}, mIoU {a['miou']:.3f}")
    if "vertices" in legend["map"]:
        lines.append(f"  map: {legend['map']['vertices']} mesh vertices, {legend['map']['points']} points")
    return "\n".join(lines)
