"""The paper's experiments as one sweep: strategies x seeds (x granularities) on one scene.

Each run is an independent, picklable RunConfig handed to an executor (in-process, or a local
process pool with `workers > 1`), so a sweep could later go to a distributed engine unchanged
(DESIGN.md). Finished runs are reused; unfinished ones resume. Runs of one seed and granularity share
the round-0 pool by construction (it depends only on the seed); the first finished round 0 of a
seed is also reused by the others (same pool, same training seed: the same field).
"""

from __future__ import annotations

import dataclasses
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .atomic import atomic_write_json
from .controller import RunConfig, RunDir, run


def sweep_specs(base: RunConfig, strategies: list[str], seeds: list[int], granularities: list[str], out: Path) -> list[RunConfig]:
    return [
        dataclasses.replace(base, strategy=s, seed=seed, granularity=g, output=out / "runs" / f"{g}-{s}-seed{seed}")
        for g in granularities
        for seed in seeds
        for s in strategies
    ]


def run_is_finished(config: RunConfig) -> bool:
    m = RunDir(config.output).read_metrics()
    return bool(m) and len(m["rounds"]) >= config.rounds


def _same_run(a: RunConfig, b: RunConfig) -> bool:
    keys = ("strategy", "output", "progress")
    return {k: v for k, v in a.to_json().items() if k not in keys} == {k: v for k, v in b.to_json().items() if k not in keys}


def share_round0(donor: RunConfig, target: RunConfig) -> None:
    """Copy a finished round 0 (pool, field, metrics row) into a fresh run of the same seed."""
    src, dst = RunDir(donor.output), RunDir(target.output)
    if (dst.path / "config.json").exists() or not _same_run(donor, target):
        return
    m = src.read_metrics()
    if not m or not m["rounds"] or not src.checkpoint(0).exists():
        return
    dst.round_dir(0).mkdir(parents=True, exist_ok=True)
    for name in ("regions.npz", "initial.npy"):
        shutil.copy2(src.path / name, dst.path / name)
    shutil.copy2(src.checkpoint(0), dst.checkpoint(0))
    row = dict(m["rounds"][0], score_seconds=0.0, select_seconds=0.0)
    atomic_write_json(dst.path / "config.json", target.to_json())
    atomic_write_json(dst.path / "metrics.json", {"dataset": m["dataset"], "rounds": [row], "round0_from": str(src.path)})


def _run_one(config: RunConfig) -> Path:
    if run_is_finished(config):
        return config.output
    return run(config, resume=(config.output / "config.json").exists())


def run_sweep(specs: list[RunConfig], workers: int = 1) -> list[Path]:
    specs = [s.resolved() for s in specs]
    if workers <= 1:
        done = []
        for spec in specs:
            for prev in done:
                share_round0(prev, spec)
            _run_one(spec)
            done.append(spec)
        return [s.output for s in specs]
    with ProcessPoolExecutor(max_workers=workers) as ex:
        return list(ex.map(_run_one, [dataclasses.replace(s, progress=False) for s in specs]))


def compare(cmd, console) -> dict:
    """`semal-plugin compare`: the sweep, then curves.png, reduction.{md,json}, ablation/granularity tables."""
    from .report import load_results, rich_table, write_report

    base = RunConfig(
        model=cmd.model, preset=cmd.preset, data=cmd.data, data_path=cmd.data_path, scene_seed=cmd.scene_seed,
        rounds=cmd.rounds, initial_fraction=cmd.initial_fraction, round_fraction=cmd.round_fraction,
        retrain=cmd.retrain, device=cmd.device, downscale=cmd.downscale,
    )
    specs = sweep_specs(base, list(cmd.strategies), list(cmd.seeds), list(cmd.granularities), Path(cmd.output))
    dirs = run_sweep(specs, workers=cmd.workers)
    reduction = write_report(load_results(dirs), Path(cmd.output))
    console.print(rich_table(reduction))
    console.print(f"report in [bold]{cmd.output}[/]: curves.png, reduction.md, reduction.json")
    return reduction
