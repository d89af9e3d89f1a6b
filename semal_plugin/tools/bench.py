"""`semal-plugin bench`: speed and memory, measured (never asserted by timed tests).

train/render live in bench_fields, select in bench_select; score and run (here) are
whole-pipeline measurements built on the loop's own pieces.
"""

from __future__ import annotations

import dataclasses
import resource
import tempfile
import time
from pathlib import Path

import numpy as np


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def score(
    model: str, config, strategy: str, frames: int, width: int, height: int, train_steps: int, device: str
) -> dict:
    """Train a field with full labels on a built-in room of `frames` frames, then time score_pool."""
    import torch

    from ..field import get_adapter, resolve_device
    from ..loop.regions import SeedsParams, cached_regions
    from ..loop.scoring import score_pool
    from ..scene import cache_root
    from ..scene.synthetic import synthetic_scene
    from ..strategies.base import get_strategy

    # Every frame is a pool frame: 180 frames x 300 superpixels is the paper's pool (54k regions).
    scene = synthetic_scene(seed=0, width=width, height=height, num_frames=frames, train_stride=1, test_offset=None)
    regions = cached_regions(scene.images[scene.train_ids], "superpixel", SeedsParams(), cache_root() / "regions")
    dev = resolve_device(device)
    cls = get_adapter(model)
    # The field is trained briefly: scoring costs the same whatever the weights (the samples come
    # from the sensor-depth grid), so a full fit would only make the benchmark slower.
    field = cls.create(scene, dataclasses.replace(config, steps=train_steps), dev, 0)
    t0 = time.perf_counter()
    field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
    fit_s = time.perf_counter() - t0
    needs = get_strategy(strategy).needs
    labelled = np.zeros(regions.num_regions, bool)
    t0 = time.perf_counter()
    stats = score_pool(field, scene, regions, labelled, needs)
    seconds = time.perf_counter() - t0
    rays = int(np.minimum(regions.sizes, 32).sum())
    out = {
        "model": model,
        "strategy": strategy,
        "frames": scene.num_frames,
        "train_frames": int(len(scene.train_ids)),
        "image_size": f"{scene.image_size[0]}x{scene.image_size[1]}",
        "regions": regions.num_regions,
        "rays": rays,
        "seconds": seconds,
        "rays_per_s": rays / seconds,
        "fit_seconds": fit_s,
        "peak_rss_mb": peak_rss_mb(),
    }
    if dev.type == "cuda":
        out["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    assert stats.num_regions == regions.num_regions
    return out


def export(run_dir: Path, round: int | None, frames: str, fuse: bool, device: str) -> dict:
    """Time `export labels` of a run's round into a temporary folder: the whole export, and the
    share spent rendering (every pixel of every frame at the scene's size) and fusing the map."""
    from ..field import resolve_device
    from .export_labels import export_labels
    from .machine import machine_info

    dev = resolve_device(device)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        _, legend = export_labels(run_dir, round, frames=frames, out_dir=Path(tmp) / "labels", fuse=fuse, device=str(dev), progress=False)
        seconds = time.perf_counter() - t0
    w, h = legend["size"]
    rays = len(legend["per_frame"]) * w * h
    return {
        **machine_info(dev),
        "precision": legend["cost"]["precision"],
        "round": legend["round"],
        "frames": len(legend["per_frame"]),
        "image_size": f"{w}x{h}",
        "rays": rays,
        "seconds": seconds,
        "render_seconds": legend["cost"]["render_seconds"],
        "render_rays_per_s": rays / max(legend["cost"]["render_seconds"], 1e-9),
        "fuse_seconds": legend["cost"]["fuse_seconds"],
        "peak_rss_mb": peak_rss_mb(),
    }


def run(config) -> dict:
    """The whole loop of a RunConfig, as `semal-plugin run` does it, in a fresh directory (a
    temporary one unless config.output names one)."""
    from ..field import resolve_device
    from ..field.performance import use_bf16
    from ..loop.controller import run as run_loop
    from ..loop.rundir import RunDir
    from .machine import machine_info

    device = resolve_device(config.device)
    model_config = config.resolved().model_config
    with tempfile.TemporaryDirectory() as tmp:
        out = config.output or Path(tmp) / "run"
        t0 = time.perf_counter()
        run_loop(dataclasses.replace(config, output=out, progress=False))
        seconds = time.perf_counter() - t0
        metrics = RunDir(out).read_metrics()
        rounds = metrics["rounds"]
    return {
        "model": config.model,
        **machine_info(device),
        "precision": "bf16" if use_bf16(getattr(model_config, "mixed_precision", "off"), device) else "fp32",
        "compile": bool(getattr(model_config, "compile", False)),  # asked for (VolumetricConfig.compile)
        "strategy": config.strategy,
        "preset": config.preset,
        "train_frames": metrics["dataset"]["frames"]["train"],
        "image_size": "x".join(map(str, metrics["dataset"]["image_size"])),
        "regions": metrics["dataset"]["num_regions"],
        "rounds": len(rounds),
        "seconds": seconds,
        "peak_rss_mb": peak_rss_mb(),
        "miou": [round(r["miou"], 4) for r in rounds],
        "labelled_fraction": [round(r["labelled_fraction"], 4) for r in rounds],
        "train_seconds": [round(r["train_seconds"], 1) for r in rounds],
        "score_seconds": [round(r["score_seconds"], 2) for r in rounds],
        "select_seconds": [round(r["select_seconds"], 3) for r in rounds],
        "eval_seconds": [round(r.get("eval_seconds", 0.0), 2) for r in rounds],
    }
