"""The paper's experiments as one sweep: strategies x seeds (x granularities) on one scene.

Each run is an independent, picklable RunConfig handed to an executor: in-process, a local process
pool (`workers > 1`), or a Ray cluster (`backend="ray"`, semal_plugin.experiments.ray_sweep).
Finished runs are reused and unfinished ones resume, each only if its stored config is the one the
sweep would run (check_reusable: more rounds may be asked, nothing else may differ). Runs of one
seed and granularity share the round-0 pool by construction (it depends only on the seed); the
first finished round 0 of a seed is also reused by the others (same pool, same training seed: the
same field).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ..atomic import atomic_write_json
from ..errors import InputError
from ..loop.config import Granularity, RunConfig, check_seed
from ..loop.controller import RESUMABLE, check_output, finished_rounds, run
from ..loop.rundir import RunDir
from ..strategies.base import get_strategy


@dataclass
class SweepConfig(RunConfig):
    """A RunConfig for every run of the sweep, and what the sweep varies: strategies x seeds x
    granularities (the inherited `strategy`, `seed` and `granularity` are set per run)."""

    strategies: list[str] = field(default_factory=lambda: ["random", "entropy", "coreset", "viewal", "maxmin"])
    """the strategies to run, each from the semal_plugin.strategies entry points (random is the
    baseline of the report's Table 1)"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """one run per strategy and seed; runs of one seed share the round-0 pool"""
    granularities: list[Granularity] = field(default_factory=lambda: ["superpixel"])
    """superpixel and/or image: both give the report's Table 2"""
    output: Path = Path("runs/compare")
    """sweep directory: runs/<granularity>-<strategy>-seed<seed>/ and the report files"""
    pixels_per_region: int | None = None
    """pixels rendered per region when scoring; None (the default here) scores every pixel, the
    paper's protocol; 32 is the fast estimator that `run` uses"""
    workers: int = 1
    """runs in parallel (local processes, --backend local); 1 runs in this process"""
    backend: Literal["local", "ray"] = "local"
    """local: this machine; ray: each round of each run is a Ray task (docs/cluster.md#running-a-sweep-on-a-cluster)"""
    address: str | None = None
    """Ray cluster to join ("auto", "ray://HOST:PORT"); default: start a local Ray instance"""
    cpus_per_run: float = 1.0
    """CPUs Ray reserves for each task (and torch's threads in it)"""
    gpus_per_run: float = 0.0
    """GPUs Ray reserves for each task (fractions share a GPU)"""

    def base(self) -> RunConfig:
        """The run config the sweep's runs share."""
        return RunConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(RunConfig)})

    def validate(self) -> None:
        """Every name and value checked before anything is trained or written."""
        for what, values in (("--strategies", self.strategies), ("--seeds", self.seeds), ("--granularities", self.granularities)):
            if not values:
                raise InputError(f"{what} needs at least one value")
            if len(set(values)) != len(values):
                raise InputError(f"{what} lists a value twice: {' '.join(map(str, values))}")
        for seed in self.seeds:
            check_seed(seed, "--seeds")
        for name in self.strategies:
            get_strategy(name)
        if self.workers < 1:
            raise InputError(f"--workers must be at least 1, got {self.workers}")
        if self.cpus_per_run <= 0 or self.gpus_per_run < 0:
            raise InputError(f"--cpus-per-run must be positive and --gpus-per-run not negative, got {self.cpus_per_run} and {self.gpus_per_run}")
        if self.backend == "local" and self.address is not None:
            raise InputError("--address names a Ray cluster: use it with --backend ray")
        if self.backend == "ray" and importlib.util.find_spec("ray") is None:
            raise InputError("--backend ray needs Ray: pip install 'semal-plugin[ray]' (or bash scripts/setup.sh --with-ray)")
        for seed in self.seeds:
            dataclasses.replace(self.base(), seed=seed, output=Path(self.output) / "runs").resolved().validate()


def sweep_specs(base: RunConfig, strategies: list[str], seeds: list[int], granularities: list[str], out: Path) -> list[RunConfig]:
    return [
        dataclasses.replace(base, strategy=s, seed=seed, granularity=g, output=out / "runs" / f"{g}-{s}-seed{seed}")
        for g in granularities
        for seed in seeds
        for s in strategies
    ]


def check_sweep_output(out: Path) -> None:
    """`compare --output` names a sweep directory, not a file, a run or a folder inside a run (a run
    holds config.json and regions.npz, loop.rundir); checked before anything is written."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--output {out}: is a file, not a sweep directory")
    if (out / "config.json").is_file():
        raise InputError(f"--output {out} holds a run (config.json), not a sweep: compare writes runs/ and its report "
                         "there, so choose another --output")
    if (out / "suite-config.json").is_file():  # semal_plugin.experiments.suite.CONFIG
        raise InputError(f"--output {out} holds a scene suite (suite-config.json), not a sweep: its sweeps are its "
                         "<scene>/ folders, so pass one of those or another --output")
    for d in out.absolute().parents:
        if (d / "config.json").is_file() and (d / "regions.npz").is_file():
            raise InputError(f"--output {out} lies inside the run {d}: compare writes runs/ and its report there, "
                             "so choose another --output")


# What a sweep may find changed in a run it reuses: what resuming may change (more rounds, device,
# progress, allow_partial) and where the run lies; anything else makes it another run.
REUSABLE = (*RESUMABLE, "output")
PATHS = ("data_path", "classes")  # equal when they name one file, however spelled


def _plain(config: RunConfig) -> dict:
    return json.loads(json.dumps(config.to_json(), default=str))


def _differences(stored, wanted, prefix: str = "") -> list[tuple[str, object, object]]:
    """(field, stored value, wanted value) for every field that differs, model_config's one by one."""
    if isinstance(stored, dict) and isinstance(wanted, dict):
        out = []
        for k in [*wanted, *(k for k in stored if k not in wanted)]:
            out += _differences(stored.get(k), wanted.get(k), f"{prefix}{k}.")
        return out
    name = prefix.removesuffix(".")
    if name in PATHS and stored is not None and wanted is not None and Path(stored).resolve() == Path(wanted).resolve():
        return []
    return [] if stored == wanted else [(name, stored, wanted)]


def check_reusable(spec: RunConfig) -> None:
    """A sweep reuses or resumes the run at spec.output only if that run is the one it would start:
    its stored config differs from `spec` at most in REUSABLE, and in rounds only by having fewer
    (a sweep adds rounds, never removes them; docs/architecture.md#run-directory). Else one
    InputError naming the file and the field, before anything is trained or written."""
    rd = RunDir(spec.output)
    if rd.path.exists() and not rd.path.is_dir():
        check_output(rd, resume=False)  # names the file where the run would go
    if not rd.config_path.exists():  # a new run (or one share_round0 began to copy: it copies again)
        return
    stored, path = rd.read_config(), rd.config_path
    if stored.rounds > spec.rounds:
        raise InputError(f"{path}: rounds is {stored.rounds}, this sweep asks for {spec.rounds}; a sweep adds rounds to its "
                         f"runs but never removes them, so pass --rounds {stored.rounds} or more, or use another --output")
    a, b = _plain(stored), _plain(spec)
    diff = _differences({k: v for k, v in a.items() if k not in REUSABLE}, {k: v for k, v in b.items() if k not in REUSABLE})
    if diff:
        name, was, now = diff[0]
        more = f" (and {len(diff) - 1} more fields differ)" if len(diff) > 1 else ""
        raise InputError(f"{path}: {name} is {json.dumps(was)}, this sweep asks for {json.dumps(now)}{more}; "
                         "use another --output")


def check_runs(specs: list[RunConfig]) -> None:
    """check_reusable for every run of the sweep, before any of them trains."""
    for spec in specs:
        check_reusable(spec.resolved())


def run_is_finished(config: RunConfig) -> bool:
    return finished_rounds(config.output) >= config.rounds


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
    check_runs(specs)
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


def compare(sweep: SweepConfig, console) -> dict:
    """`semal-plugin compare`: the sweep, then curves.png, reduction.{md,json}, ablation/granularity tables."""
    from .report import load_results, rich_table, write_report

    sweep.validate()
    out = Path(sweep.output)
    check_sweep_output(out)
    specs = sweep_specs(sweep.base().resolved(), list(sweep.strategies), list(sweep.seeds), list(sweep.granularities), out)
    check_runs(specs)  # both backends: a stored run that is not this sweep's is refused before any trains
    if sweep.backend == "ray":
        from .ray_sweep import run_sweep_ray

        dirs = run_sweep_ray([s.resolved() for s in specs], sweep.address, sweep.cpus_per_run, sweep.gpus_per_run, console)
    else:
        dirs = run_sweep(specs, workers=sweep.workers)
    reduction = write_report(load_results(dirs), out)
    console.print(rich_table(reduction))
    console.print(f"report in [bold]{out}[/]: curves.png, reduction.md, reduction.json")
    return reduction
