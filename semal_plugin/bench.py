"""`semal-plugin bench`: speed and memory, measured (never asserted by timed tests).

train/render live in bench_fields, select in bench_select; score and run are whole-pipeline
measurements built on the controller's own pieces.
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


def train(cmd) -> dict:
    from .bench_fields import bench_train

    return bench_train(cmd.model, cmd.preset, steps=cmd.steps, device=cmd.device)


def render(cmd) -> dict:
    from .bench_fields import bench_render

    return bench_render(cmd.model, cmd.preset, rays=cmd.rays, device=cmd.device)


def select(cmd) -> dict:
    from .bench_select import bench_select, bench_select_scaling

    if cmd.scaling:
        rows = bench_select_scaling(cmd.strategy, k_fraction=cmd.k / cmd.regions)
        return {f"seconds_at_{r['regions']}": r["seconds"] for r in rows} | {"strategy": cmd.strategy}
    return bench_select(cmd.strategy, cmd.regions, cmd.k, feature_dim=cmd.feature_dim)


def score(cmd) -> dict:
    """Train a field with full labels on a built-in room of `frames` frames, then time score_pool."""
    import torch

    from .controller import cache_dir
    from .datasets.synthetic import synthetic_scene
    from .field import get_adapter, resolve_device
    from .regions import SeedsParams, cached_regions
    from .scoring import score_pool
    from semal_plugin.strategies.base import get_strategy

    # Every frame is a pool frame: 180 frames x 300 superpixels is the paper's pool (54k regions).
    scene = synthetic_scene(seed=0, width=cmd.width, height=cmd.height, num_frames=cmd.frames, train_stride=1, test_offset=None)
    regions = cached_regions(scene.images[scene.train_ids], "superpixel", SeedsParams(), cache_dir() / "regions")
    device = resolve_device(cmd.device)
    cls = get_adapter(cmd.model)
    # The field is trained briefly: scoring costs the same whatever the weights (the samples come
    # from the sensor-depth grid), so a full fit would only make the benchmark slower.
    config = dataclasses.replace(cls.preset_config(cmd.preset), steps=cmd.train_steps)
    field = cls.create(scene, cmd.preset, device, 0, config=config)
    t0 = time.perf_counter()
    field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
    fit_s = time.perf_counter() - t0
    needs = get_strategy(cmd.strategy).needs
    labelled = np.zeros(regions.num_regions, bool)
    t0 = time.perf_counter()
    stats = score_pool(field, scene, regions, labelled, needs)
    seconds = time.perf_counter() - t0
    rays = int(np.minimum(regions.sizes, 32).sum())
    out = {
        "model": cmd.model,
        "preset": cmd.preset,
        "strategy": cmd.strategy,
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
    if torch.cuda.is_available() and device.type == "cuda":
        out["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    assert stats.num_regions == regions.num_regions
    return out


def run(cmd) -> dict:
    """The whole loop, as `semal-plugin run` does it, in a fresh directory."""
    from .controller import RunConfig, RunDir
    from .controller import run as run_loop

    with tempfile.TemporaryDirectory() as tmp:
        out = cmd.output or Path(tmp) / "run"
        cfg = RunConfig(model=cmd.model, strategy=cmd.strategy, preset=cmd.preset, rounds=cmd.rounds, device=cmd.device, output=out, progress=False)
        t0 = time.perf_counter()
        run_loop(cfg)
        seconds = time.perf_counter() - t0
        rounds = RunDir(out).read_metrics()["rounds"]
    return {
        "model": cmd.model,
        "strategy": cmd.strategy,
        "preset": cmd.preset,
        "rounds": len(rounds),
        "seconds": seconds,
        "peak_rss_mb": peak_rss_mb(),
        "miou": [round(r["miou"], 4) for r in rounds],
        "labelled_fraction": [round(r["labelled_fraction"], 4) for r in rounds],
        "train_seconds": [round(r["train_seconds"], 1) for r in rounds],
        "score_seconds": [round(r["score_seconds"], 2) for r in rounds],
    }
