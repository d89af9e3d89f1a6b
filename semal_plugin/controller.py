"""The active-learning loop (paper Sec. III, Alg. 1): train -> score -> select -> oracle -> retrain.

A run is a pure function of its resolved RunConfig: config in, run directory out (DESIGN.md,
"Growing past one machine"). Run directory layout; every file is written atomically and nothing
already there is removed:
    config.json                  the resolved RunConfig
    metrics.json                 {"dataset": {...}, "rounds": [{"round", "labelled_regions",
                                 "labelled_fraction", "miou", "per_class_iou", "accuracy", "psnr",
                                 "train_seconds", "score_seconds", "select_seconds"}, ...]}
    regions.npz                  the region partition of the training frames (semal_plugin.regions)
    initial.npy                  the random round-0 pool (region ids)
    pool.npz                     round in which each region was labelled (-1 = unlabelled)
    rounds/<k>/field.ckpt        the field trained on the pool of round k
    rounds/<k>/selected.npy      region ids chosen with that field for round k+1 (absent in the last)
The pool of round k is initial.npy plus rounds/<j>/selected.npy for j < k, so a run that stopped
anywhere resumes exactly (`--resume DIR`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from .atomic import atomic_write_bytes, atomic_write_json
from .errors import InputError
from .field import FieldModel, get_adapter, resolve_device
from .metrics import compute_metrics
from .oracle import GroundTruthOracle
from .pool import LabelledPool
from .regions import Regions, SeedsParams, cached_regions
from .scene import Scene
from .scoring import score_pool


@dataclass
class RunConfig:
    """One active-learning run (paper Sec. IV-B: 4 rounds, 5% random start, +5% per round)."""

    model: str = "semantic_nerf"
    """field adapter, from the semal_plugin.adapters entry points"""
    strategy: str = "maxmin"
    """selection strategy, from the semal_plugin.strategies entry points"""
    data: Literal["synthetic", "replica", "scannet", "nerfstudio"] = "synthetic"
    data_path: Path | None = None
    """scene directory; for synthetic, default: the cached built-in room of --scene-seed"""
    scene_seed: int = 0
    """which built-in synthetic room (only for --data synthetic without --data-path)"""
    granularity: Literal["superpixel", "image"] = "superpixel"
    preset: Literal["tiny", "fast", "paper"] = "fast"
    seed: int = 0
    """seeds the round-0 pool, training and pixel sampling"""
    rounds: int = 4
    initial_fraction: float = 0.05
    round_fraction: float = 0.05
    retrain: Literal["scratch", "warm"] = "scratch"
    """scratch: a new field each round (the paper's); warm: continue from the last round's weights"""
    output: Path | None = None
    """run directory, default runs/<model>-<strategy>-<granularity>-seed<seed>"""
    device: str = "auto"
    downscale: float | None = None
    """working resolution = source / downscale; default per preset (tiny 4, fast 2, paper 1)"""
    superpixels: int = 300
    pixels_per_region: int | None = 32
    """pixels rendered per region when scoring (seeded subset); None scores every pixel"""
    progress: bool = True

    def resolved(self) -> "RunConfig":
        out = self.output or Path("runs") / f"{self.model}-{self.strategy}-{self.granularity}-seed{self.seed}"
        down = self.downscale if self.downscale is not None else PRESET_DOWNSCALE[self.preset]
        return dataclasses.replace(self, output=Path(out), downscale=float(down))

    def to_json(self) -> dict:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict) -> "RunConfig":
        fields = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in fields}
        for k in ("data_path", "output"):
            if kw.get(k) is not None:
                kw[k] = Path(kw[k])
        return cls(**kw)


PRESET_DOWNSCALE = {"tiny": 4.0, "fast": 2.0, "paper": 1.0}


def cache_dir() -> Path:
    import os

    return Path(os.environ.get("SEMAL_PLUGIN_CACHE", Path.home() / ".cache" / "semal-plugin"))


def load_working_scene(config: RunConfig) -> Scene:
    from .datasets import load_scene

    scene = load_scene(config.data, config.data_path, seed=config.scene_seed)
    return scene.downscaled(config.downscale) if config.downscale != 1 else scene


def budget(fraction: float, num_regions: int) -> int:
    """Regions per batch: the fraction of the pool, at least one (image granularity has few)."""
    return max(1, int(round(fraction * num_regions)))


def _validate(config: RunConfig) -> None:
    if config.rounds < 1:
        raise InputError(f"--rounds must be at least 1, got {config.rounds}")
    for name in ("initial_fraction", "round_fraction"):
        v = getattr(config, name)
        if not 0 < v <= 1:
            raise InputError(f"--{name.replace('_', '-')} must lie in (0, 1], got {v}")
    if config.pixels_per_region is not None and config.pixels_per_region < 1:
        raise InputError(f"--pixels-per-region must be positive, got {config.pixels_per_region}")


class RunDir:
    """Reads and writes one run directory (layout in the module docstring)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def round_dir(self, k: int) -> Path:
        return self.path / "rounds" / str(k)

    def checkpoint(self, k: int) -> Path:
        return self.round_dir(k) / "field.ckpt"

    def selected_path(self, k: int) -> Path:
        return self.round_dir(k) / "selected.npy"

    def read_config(self) -> RunConfig:
        p = self.path / "config.json"
        try:
            return RunConfig.from_json(json.loads(p.read_text()))
        except FileNotFoundError:
            raise InputError(f"{p}: no run here (config.json is missing)") from None
        except (json.JSONDecodeError, TypeError) as e:
            raise InputError(f"{p}: not a valid run config ({e})") from None

    def read_metrics(self) -> dict | None:
        p = self.path / "metrics.json"
        if not p.exists():
            return None
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise InputError(f"{p}: not valid JSON ({e})") from None

    def save_ids(self, path: Path, ids: np.ndarray) -> None:
        import io

        buf = io.BytesIO()
        np.save(buf, np.asarray(ids, np.int64))
        atomic_write_bytes(path, buf.getvalue())

    def load_ids(self, path: Path) -> np.ndarray:
        try:
            return np.load(path).astype(np.int64)
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: not a readable selection file ({e})") from None


@dataclass
class OpenRun:
    """A run directory opened for reading (export, view, report)."""

    run: RunDir
    config: RunConfig
    scene: Scene
    regions: Regions
    pool_round_of: np.ndarray

    device: str = "auto"

    def field(self, k: int) -> FieldModel:
        ckpt = self.run.checkpoint(k)
        if not ckpt.exists():
            raise InputError(f"{ckpt}: round {k} has no trained field")
        return get_adapter(self.config.model).load(ckpt, resolve_device(self.device))

    def selected(self, k: int) -> np.ndarray:
        p = self.run.selected_path(k)
        if not p.exists():
            raise InputError(f"{p}: round {k} made no selection")
        return self.run.load_ids(p)


def open_run(path: Path, device: str = "auto") -> OpenRun:
    """Open a run for reading; fields load on `device` (a CUDA-trained run opens on a CPU machine)."""
    run = RunDir(path)
    config = run.read_config()
    regions = Regions.load(run.path / "regions.npz")
    pool = LabelledPool.load(run.path / "pool.npz")
    return OpenRun(run, config, load_working_scene(config), regions, pool.round_of, device)


def evaluate(field: FieldModel, scene: Scene, frames: np.ndarray) -> dict:
    """Held-out mIoU, per-class IoU, accuracy and PSNR over whole rendered frames."""
    conf = np.zeros((scene.num_classes, scene.num_classes), np.int64)
    se, npx = 0.0, 0
    for frame in frames:
        out = field.render_frame(scene, int(frame))
        pred = out.logits.argmax(-1).cpu().numpy()
        conf += compute_metrics(scene.labels[frame].ravel(), pred, scene.num_classes).confusion
        if out.rgb is not None:
            gt = torch.from_numpy(scene.images[frame].reshape(-1, 3)).to(out.rgb.device).float() / 255
            se += float(((out.rgb.float() - gt) ** 2).sum())
            npx += gt.numel()
    from .metrics import SegmentationMetrics

    m = SegmentationMetrics.from_confusion(conf)
    psnr = -10 * math.log10(se / npx) if npx and se > 0 else None
    return {
        "miou": m.miou,
        "per_class_iou": {n: (None if np.isnan(v) else float(v)) for n, v in zip(scene.class_names, m.per_class_iou)},
        "accuracy": m.accuracy,
        "psnr": psnr,
    }


def dataset_summary(config: RunConfig, scene: Scene, regions: Regions) -> dict:
    w, h = scene.image_size
    return {
        "name": scene.name,
        "kind": config.data,
        "path": str(config.data_path) if config.data_path else None,
        "image_size": [w, h],
        "frames": {"train": int(len(scene.train_ids)), "test": int(len(scene.test_ids))},
        "num_classes": scene.num_classes,
        "class_names": scene.class_names,
        "num_regions": regions.num_regions,
        "granularity": regions.granularity,
    }


def run(config: RunConfig, resume: bool = False, console: Console | None = None) -> Path:
    """Run (or resume) the active-learning loop; returns the run directory."""
    console = console or Console()
    config = config.resolved()
    _validate(config)
    rd = RunDir(config.output)
    if resume:
        config = dataclasses.replace(rd.read_config(), progress=config.progress)
    elif (rd.path / "config.json").exists():
        raise InputError(f"{rd.path} already holds a run: pass --resume {rd.path} to continue it, or choose another --output")
    adapter = get_adapter(config.model)
    if not adapter.trainable:  # refuse before anything is written to the run directory
        raise InputError(f"model '{config.model}' renders a field but cannot train one, and every round retrains: choose a trainable --model")
    from semal_plugin.strategies.base import get_strategy

    strategy = get_strategy(config.strategy)
    device = resolve_device(config.device)
    scene = load_working_scene(config)
    train_labels = scene.labels[scene.train_ids]
    regions = cached_regions(scene.images[scene.train_ids], config.granularity, SeedsParams(config.superpixels), cache_dir() / "regions")
    oracle = GroundTruthOracle(train_labels, regions)
    R = regions.num_regions

    rd.path.mkdir(parents=True, exist_ok=True)
    if not resume:
        atomic_write_json(rd.path / "config.json", config.to_json())
        regions.save(rd.path / "regions.npz")
    metrics = rd.read_metrics() or {"dataset": dataset_summary(config, scene, regions), "rounds": []}

    # The pool of round k: the random initial set plus every earlier selection (module docstring).
    initial_path = rd.path / "initial.npy"
    if initial_path.exists():
        initial = rd.load_ids(initial_path)
    else:
        initial = np.random.default_rng(config.seed).choice(R, size=min(R, budget(config.initial_fraction, R)), replace=False)
        rd.save_ids(initial_path, np.sort(initial))
    pool = LabelledPool(R)
    pool.add(initial, 0)
    start = len(metrics["rounds"])
    k_batch = budget(config.round_fraction, R)

    def select(field: FieldModel, k: int, row: dict) -> np.ndarray:
        """Round k's field picks the regions of round k+1 (kept if a stopped run already chose)."""
        if rd.selected_path(k).exists():
            return rd.load_ids(rd.selected_path(k))
        t0 = time.perf_counter()
        stats = score_pool(field, scene, regions, pool.labelled, strategy.needs, config.pixels_per_region, seed=config.seed + k)
        row["score_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        chosen = strategy.select(stats, k_batch, np.random.default_rng([config.seed, k]))
        row["select_seconds"] = time.perf_counter() - t0
        rd.save_ids(rd.selected_path(k), chosen)
        return chosen

    for j in range(start):
        if j + 1 < config.rounds:
            if not rd.selected_path(j).exists():  # a round finished elsewhere (compare shares round 0)
                select(adapter.load(rd.checkpoint(j), device), j, metrics["rounds"][j])
            pool.add(rd.load_ids(rd.selected_path(j)), j + 1)

    field = None
    for k in range(start, config.rounds):
        row = {"round": k, "labelled_regions": int(pool.labelled.sum()), "labelled_fraction": oracle.labelled_fraction(pool)}
        torch.manual_seed(config.seed)
        if field is None or config.retrain == "scratch":
            if config.retrain == "warm" and k > 0 and rd.checkpoint(k - 1).exists():
                field = adapter.load(rd.checkpoint(k - 1), device)
            else:
                field = adapter.create(scene, config.preset, device, config.seed)
        if config.progress:
            console.print(f"[bold]round {k}[/]: {row['labelled_regions']} regions labelled ({100 * row['labelled_fraction']:.2f}% of pixels)")
        t0 = time.perf_counter()
        field.fit(scene, oracle.label_maps(pool), progress=config.progress)
        row["train_seconds"] = time.perf_counter() - t0
        _save_field(field, rd.checkpoint(k))
        row.update(evaluate(field, scene, scene.test_ids))
        row["score_seconds"] = row["select_seconds"] = 0.0
        if k + 1 < config.rounds:
            pool.add(select(field, k, row), k + 1)
        pool.save(rd.path / "pool.npz")
        metrics["rounds"].append(row)
        atomic_write_json(rd.path / "metrics.json", metrics)
        if config.progress:
            console.print(rounds_table(metrics))
    pool.save(rd.path / "pool.npz")
    return rd.path


def _save_field(field: FieldModel, path: Path) -> None:
    """Checkpoint through a temporary name so a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    field.save(tmp)
    tmp.replace(path)


def rounds_table(metrics: dict) -> Table:
    t = Table(title="active learning rounds")
    for col in ("round", "labelled", "mIoU", "accuracy", "PSNR", "train s", "score s", "select s"):
        t.add_column(col, justify="right")
    for r in metrics["rounds"]:
        t.add_row(
            str(r["round"]),
            f"{100 * r['labelled_fraction']:.2f}%",
            f"{100 * r['miou']:.2f}",
            f"{100 * r['accuracy']:.2f}",
            "-" if r.get("psnr") is None else f"{r['psnr']:.2f}",
            f"{r['train_seconds']:.1f}",
            f"{r['score_seconds']:.2f}",
            f"{r['select_seconds']:.3f}",
        )
    return t
