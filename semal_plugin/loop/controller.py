"""The active-learning loop (paper Sec. III, Alg. 1): train -> score -> select -> oracle -> retrain.

A run is a pure function of its resolved RunConfig: config in, run directory out (layout in
semal_plugin.loop.rundir), so a sweep can hand runs to any executor.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from ..errors import InputError
from ..field import FieldModel, get_adapter, resolve_device
from ..scene import Scene, cache_root
from ..strategies.base import get_strategy
from .config import RunConfig, working_scene
from .metrics import evaluate
from .oracle import GroundTruthOracle
from .pool import LabelledPool
from .regions import Regions, SeedsParams, cached_regions
from .rundir import RunDir
from .scoring import score_pool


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
    elif rd.config_path.exists():
        raise InputError(f"{rd.path} already holds a run: pass --resume {rd.path} to continue it, or choose another --output")
    adapter = get_adapter(config.model)
    if not adapter.trainable:  # refuse before anything is written to the run directory
        raise InputError(f"model '{config.model}' renders a field but cannot train one, and every round retrains: choose a trainable --model")
    strategy = get_strategy(config.strategy)
    device = resolve_device(config.device)
    scene = working_scene(config)
    train_labels = scene.labels[scene.train_ids]
    regions = cached_regions(scene.images[scene.train_ids], config.granularity, SeedsParams(config.superpixels), cache_root() / "regions")
    oracle = GroundTruthOracle(train_labels, regions)
    R = regions.num_regions

    rd.path.mkdir(parents=True, exist_ok=True)
    if not resume:
        rd.write_config(config)
        regions.save(rd.regions_path)
    metrics = rd.read_metrics() or {"dataset": dataset_summary(config, scene, regions), "rounds": []}

    # The pool of round k: the random initial set plus every earlier selection (rundir docstring).
    if rd.initial_path.exists():
        initial = rd.load_ids(rd.initial_path)
    else:
        initial = np.random.default_rng(config.seed).choice(R, size=min(R, budget(config.initial_fraction, R)), replace=False)
        rd.save_ids(rd.initial_path, np.sort(initial))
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
                field = adapter.create(scene, config.model_config, device, config.seed)
        if config.progress:
            console.print(f"[bold]round {k}[/]: {row['labelled_regions']} regions labelled ({100 * row['labelled_fraction']:.2f}% of pixels)")
        t0 = time.perf_counter()
        field.fit(scene, oracle.label_maps(pool), progress=config.progress)
        row["train_seconds"] = time.perf_counter() - t0
        rd.save_field(field, k)
        row.update(evaluate(field, scene, scene.test_ids))
        row["score_seconds"] = row["select_seconds"] = 0.0
        if k + 1 < config.rounds:
            pool.add(select(field, k, row), k + 1)
        pool.save(rd.pool_path)
        metrics["rounds"].append(row)
        rd.write_metrics(metrics)
        if config.progress:
            console.print(rounds_table(metrics))
    pool.save(rd.pool_path)
    return rd.path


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
