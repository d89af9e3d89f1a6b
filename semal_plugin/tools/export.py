"""Export of one round's selection for inspection (paper appendix, Fig. 4) and for the Open3D viewer.

Per training frame with selected regions: ``frames/<frame>_overlay.png`` (selected superpixels
tinted and outlined on the image), ``_mask.png`` (255 = selected) and ``_entropy.png`` (the
rendered pixel entropy, the paper's "uncertainty map"). For the scene: ``points.ply`` (every
training pixel back-projected with its rendered depth, o + D(r) d; selected regions in the highlight
colour, the rest in the colour of the predicted class), ``cameras.ply`` (the training camera frusta
as a line set, frames holding selected regions highlighted) and ``legend.json`` (class colours).

Entropy maps are colour-mapped with entropy / log(C), the maximum possible entropy of C classes,
so that colours mean the same in every frame and every round (no per-image stretching).

The point cloud is subsampled on a regular pixel grid (the same stride in u and v, every frame)
so that it holds at most `max_points` points; frames with selections are rendered in full for their
maps and subsampled the same way for the cloud. Every file is written atomically.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import open3d as o3d
import torch

from ..atomic import atomic_write, atomic_write_bytes, atomic_write_json
from ..errors import InputError
from ..field import FieldModel
from ..field.base import ExportsOnnx
from ..geometry.rays import pixel_rays
from ..scene import Scene
from ..loop.rundir import RunDir, open_run
from ..loop.scoring import pixel_entropy

HIGHLIGHT = np.array([255, 0, 255], dtype=np.uint8)  # selected regions; reserved, no class gets it
CAMERA_RGB = np.array([128, 128, 128], dtype=np.uint8)
ENTROPY_CMAP = "inferno"
DEFAULT_MAX_POINTS = 500_000


def class_palette(num_classes: int) -> np.ndarray:
    """[C, 3] uint8 colours, the same for every call with the same C and distinct from HIGHLIGHT.

    Up to 20 classes: matplotlib's tab20, the saturated shades first. Beyond: hues on the golden
    angle, skipping the arc around the highlight's magenta.
    """
    if num_classes <= 20:
        tab = np.asarray(matplotlib.colormaps["tab20"].colors)
        order = np.r_[np.arange(0, 20, 2), np.arange(1, 20, 2)]
        return np.round(tab[order[:num_classes]] * 255).astype(np.uint8)
    golden = (np.arange(num_classes) * 0.6180339887498949) % 1.0
    lo, arc = 0.78, 0.1  # magenta sits at hue 5/6 = 0.83
    hue = golden * (1 - arc)
    hue = np.where(hue >= lo, hue + arc, hue)
    sat = 0.55 + 0.35 * ((np.arange(num_classes) // 7) % 2)
    hsv = np.stack([hue * 179, sat * 255, np.full(num_classes, 230.0)], -1).round().astype(np.uint8)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0]


def entropy_colours(entropy: np.ndarray, num_classes: int) -> np.ndarray:
    """Pixel entropy (nats) -> uint8 RGB, normalised by log(C) (see the module docstring)."""
    scale = math.log(max(num_classes, 2))  # a one-class field has zero entropy everywhere
    rgba = matplotlib.colormaps[ENTROPY_CMAP](np.clip(entropy / scale, 0.0, 1.0))
    return np.round(rgba[..., :3] * 255).astype(np.uint8)


def selection_overlays(
    image: np.ndarray, region_map: np.ndarray, selected_ids: np.ndarray, entropy: np.ndarray, num_classes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(overlay [H,W,3] uint8, mask [H,W] uint8 0/255, entropy map [H,W,3] uint8) of one frame.

    The overlay blends the highlight colour 50% into the selected superpixels and draws their
    boundaries (pixels of a selected region with a 4-neighbour in another region) in full highlight.
    """
    mask = np.isin(region_map, np.asarray(selected_ids))
    edge = np.zeros_like(mask)
    dx = region_map[:, 1:] != region_map[:, :-1]
    dy = region_map[1:, :] != region_map[:-1, :]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    overlay = image.copy()
    overlay[mask] = ((image[mask].astype(np.uint16) + HIGHLIGHT) // 2).astype(np.uint8)
    overlay[mask & edge] = HIGHLIGHT
    return overlay, mask.astype(np.uint8) * 255, entropy_colours(entropy, num_classes)


def scene_point_cloud(
    points: np.ndarray, predicted_class: np.ndarray, selected: np.ndarray, palette: np.ndarray
) -> o3d.geometry.PointCloud:
    """Points coloured by predicted class, selected ones in the highlight colour."""
    rgb = np.where(np.asarray(selected, bool)[:, None], HIGHLIGHT, palette[np.asarray(predicted_class)])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd.colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
    return pcd


def camera_frusta(
    poses: np.ndarray, intrinsics: np.ndarray, width: int, height: int, scale: float, highlight: np.ndarray
) -> o3d.geometry.LineSet:
    """One pyramid per camera (OpenCV: z forward, y down): apex at the centre, rim = the image
    corners at z-depth `scale`; 5 points and 8 lines (4 to the apex, 4 on the rim) per camera."""
    poses = np.asarray(poses, np.float64)
    K = np.broadcast_to(np.asarray(intrinsics, np.float64), (len(poses), 3, 3))
    # Image corners in the continuous pixel convention of semal_plugin.geometry.rays: [0, W] x [0, H].
    u = np.array([0.0, width, width, 0.0])
    v = np.array([0.0, 0.0, height, height])
    x = (u[None] - K[:, 0, 2, None]) / K[:, 0, 0, None]
    y = (v[None] - K[:, 1, 2, None]) / K[:, 1, 1, None]
    rim = np.stack([x, y, np.ones_like(x)], -1) * scale  # [n, 4, 3] camera frame
    cam = np.concatenate([np.zeros((len(poses), 1, 3)), rim], 1)  # apex first
    world = cam @ poses[:, :3, :3].transpose(0, 2, 1) + poses[:, None, :3, 3]
    one = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1]])
    lines = (one[None] + 5 * np.arange(len(poses))[:, None, None]).reshape(-1, 2)
    rgb = np.where(np.asarray(highlight, bool)[:, None], HIGHLIGHT, CAMERA_RGB)
    ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(world.reshape(-1, 3)), o3d.utility.Vector2iVector(lines))
    ls.colors = o3d.utility.Vector3dVector(np.repeat(rgb, 8, 0).astype(np.float64) / 255.0)
    return ls


def _png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", rgb[..., ::-1] if rgb.ndim == 3 else rgb)
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(name))


def write_export(
    out_dir: Path,
    frames: list[dict],
    selected_ids: np.ndarray,
    points: np.ndarray,
    pred: np.ndarray,
    selected_mask: np.ndarray,
    poses: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    class_names: list[str],
    camera_highlight: np.ndarray | None = None,
    frustum_scale: float | None = None,
    meta: dict | None = None,
) -> dict:
    """Write the frame pictures, points.ply, cameras.ply and legend.json under out_dir.

    frames: dicts with name, image [H,W,3] uint8, region_map [H,W], entropy [H,W] (nats).
    camera_highlight: [n] bool, cameras to draw in the highlight colour (default none).
    frustum_scale: frustum depth in scene units; default 5% of the diagonal of the cloud's
    2-98 percentile box, so frusta stay readable whatever the scene's size.
    Returns {"points", "cameras", "legend": Path, "frames": {name: {"overlay", "mask", "entropy"}}}.
    """
    out_dir = Path(out_dir)
    (out_dir / "frames").mkdir(parents=True, exist_ok=True)
    palette = class_palette(len(class_names))
    written: dict = {"frames": {}}
    for f in frames:
        pics = selection_overlays(f["image"], f["region_map"], selected_ids, f["entropy"], len(class_names))
        paths = {}
        for kind, pic in zip(("overlay", "mask", "entropy"), pics):
            paths[kind] = out_dir / "frames" / f"{_safe_name(f['name'])}_{kind}.png"
            atomic_write_bytes(paths[kind], _png_bytes(pic))
        written["frames"][f["name"]] = paths

    pcd = scene_point_cloud(points, pred, selected_mask, palette)
    written["points"] = out_dir / "points.ply"
    atomic_write(written["points"], lambda p: o3d.io.write_point_cloud(str(p), pcd))

    if frustum_scale is None:
        ref = np.asarray(points) if len(points) else np.asarray(poses)[:, :3, 3]
        lo, hi = np.percentile(ref, [2, 98], axis=0) if len(ref) else (np.zeros(3), np.zeros(3))
        frustum_scale = float(0.05 * np.linalg.norm(hi - lo)) or 0.1
    highlight = np.zeros(len(poses), bool) if camera_highlight is None else camera_highlight
    ls = camera_frusta(poses, K, width, height, frustum_scale, highlight)
    written["cameras"] = out_dir / "cameras.ply"
    atomic_write(written["cameras"], lambda p: o3d.io.write_line_set(str(p), ls))

    written["legend"] = out_dir / "legend.json"
    atomic_write_json(
        written["legend"],
        {
            "classes": [{"id": i, "name": n, "rgb": palette[i].tolist()} for i, n in enumerate(class_names)],
            "selected_rgb": HIGHLIGHT.tolist(),
            "camera_rgb": CAMERA_RGB.tolist(),
            "camera_highlight_rgb": HIGHLIGHT.tolist(),
            "entropy": {"colormap": ENTROPY_CMAP, "range_nats": [0.0, math.log(max(len(class_names), 2))]},
            "frustum_scale": frustum_scale,
            "num_points": int(len(points)),
            **(meta or {}),
        },
    )
    return written


def selected_rounds(run_dir: Path) -> list[int]:
    """Rounds k that have a rounds/<k>/selected.npy, ascending."""
    rounds = Path(run_dir) / "rounds"
    if not rounds.is_dir():
        return []
    return sorted(int(p.name) for p in rounds.iterdir() if p.name.isdigit() and (p / "selected.npy").is_file())


def resolve_round(run_dir: Path, round: int | None) -> int:
    """The requested round, or the latest one with a selection."""
    RunDir(run_dir).require()
    have = selected_rounds(run_dir)
    if not have:
        raise InputError(f"{Path(run_dir) / 'rounds'} holds no <k>/selected.npy: this run has selected nothing yet")
    if round is None:
        return have[-1]
    if round not in have:
        raise InputError(
            f"{Path(run_dir) / 'rounds' / str(round) / 'selected.npy'} does not exist: rounds with a selection are "
            + ", ".join(map(str, have))
        )
    return round


def default_export_dir(run_dir: Path, round: int) -> Path:
    return Path(run_dir) / "export" / f"round{round}"


def check_export_dir(out_dir: Path, run_dir: Path, round: int) -> None:
    """Refuse, before anything is rendered or written, an --output that is a file or a folder
    holding files that are not an earlier export of this run's round (its legend.json says so):
    the export never overwrites a file it did not write."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: --output is a file, not a folder")
    if not out_dir.is_dir() or not any(out_dir.iterdir()):
        return
    try:
        legend = json.loads((out_dir / "legend.json").read_text())
    except (OSError, ValueError):
        legend = None
    ours = isinstance(legend, dict) and isinstance(legend.get("run"), str) and legend.get("round") == round
    if not (ours and Path(legend["run"]).resolve() == Path(run_dir).resolve()):
        raise InputError(f"{out_dir}: holds files that are not an export of round {round} of this run: pass a new or empty --output folder")
    if (out_dir / "frames").exists() and not (out_dir / "frames").is_dir():
        raise InputError(f"{out_dir / 'frames'}: is a file where the export writes a folder")


def _entropy_and_class(logits: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Pixel entropy -sum p log p (nats, paper Eq. 4) and argmax class, computed on the field's device."""
    return pixel_entropy(logits).cpu().numpy(), logits.argmax(-1).cpu().numpy()


def export_selection(
    scene: Scene,
    region_maps: np.ndarray,
    selected_ids: np.ndarray,
    field: FieldModel,
    out_dir: Path,
    max_points: int = DEFAULT_MAX_POINTS,
    progress: bool = True,
    meta: dict | None = None,
) -> dict:
    """Render the training frames with `field` and write the export (see write_export).

    region_maps: [n_train, H, W] global region ids, frame order = scene.train_ids.
    """
    w, h = scene.image_size
    n_train = len(scene.train_ids)
    selected_ids = np.asarray(selected_ids, np.int64)
    masks = np.isin(region_maps, selected_ids)
    has_sel = masks.any(axis=(1, 2))
    stride = max(1, math.ceil(math.sqrt(n_train * w * h / max_points)))
    gv, gu = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    gu, gv = gu.ravel(), gv.ravel()
    frames, pts, preds, sels = [], [], [], []
    it = range(n_train)
    if progress:
        from rich.progress import track

        it = track(it, description="rendering training frames")
    for i in it:
        fid = int(scene.train_ids[i])
        if has_sel[i]:
            out = field.render_frame(scene, fid)
            ent, cls = _entropy_and_class(out.logits)
            frames.append({"name": scene.frame_names[fid], "image": scene.images[fid],
                           "region_map": region_maps[i], "entropy": ent.reshape(h, w)})
            grid = gv * w + gu
            depth, cls = out.depth[torch.from_numpy(grid).to(out.depth.device)].cpu().numpy(), cls[grid]
        else:
            out = field.render_pixels(scene, fid, gu, gv)
            depth, cls = out.depth.cpu().numpy(), out.logits.argmax(-1).cpu().numpy()
        o, d = pixel_rays(scene.intrinsics[fid], scene.poses[fid], gu, gv)
        ok = np.isfinite(depth) & (depth > 0)  # no surface along the ray: nothing to place
        pts.append((o + depth[:, None] * d)[ok])
        preds.append(cls[ok])
        sels.append(masks[i][gv, gu][ok])
    poses = scene.poses[scene.train_ids]
    return write_export(
        out_dir, frames, selected_ids, np.concatenate(pts), np.concatenate(preds), np.concatenate(sels),
        poses, scene.intrinsics[scene.train_ids], w, h, class_names=list(scene.class_names),
        camera_highlight=has_sel, meta={"pixel_stride": stride, **(meta or {})},
    )


def export_run(
    run_dir: Path, round: int | None = None, out_dir: Path | None = None, device: str = "auto",
    max_points: int = DEFAULT_MAX_POINTS, progress: bool = True, onnx: bool = False,
) -> Path:
    """Export the selection made with round `round`'s field (default: the latest round that
    selected) into out_dir (default run_dir/export/round<k>); with `onnx`, the field itself too
    (field.onnx, for the `onnx` adapter and other runtimes). Returns out_dir."""

    run_dir = Path(run_dir)
    k = resolve_round(run_dir, round)
    out_dir = default_export_dir(run_dir, k) if out_dir is None else Path(out_dir)
    check_export_dir(out_dir, run_dir, k)
    # The export's device wins over the one recorded at training time (a GPU run viewed on a laptop).
    run = open_run(run_dir, device=device)
    field = run.field(k)
    if onnx and not isinstance(field, ExportsOnnx):
        raise InputError(f"{run_dir}: the '{field.name}' field of this run has no ONNX export")
    export_selection(
        run.scene, run.regions.maps, run.selected(k), field, out_dir, max_points=max_points,
        progress=progress, meta={"run": str(run_dir), "round": k},
    )
    if onnx:
        field.export_onnx(out_dir / "field.onnx")
    return out_dir
