"""`compare --backend ray`: the sweep as a Ray task graph, for clusters
(docs/cluster.md#running-a-sweep-on-a-cluster).

Each task advances one run by one round, so a worker that dies costs one round, and Ray's task
retries redo only that: per seed (and granularity) one task trains round 0; every strategy's run
of that seed starts from it (the local backend's round-0 sharing, as a dependency in the graph),
then one task per later round depends on the previous one. A task gets and returns the run
directory as a tar archive (config, metrics, pool, selections, checkpoints), so the workers need not
share a filesystem with the driver; the driver writes every returned round into --output at once,
file by file atomically, and an interrupted sweep resumes from what is there: finished runs are
reused, unfinished ones continue from their last finished round. A run whose task fails (after
Ray's retries) is reported by name with its error while the others finish.
"""

from __future__ import annotations

import dataclasses
import io
import tarfile
import tempfile
from collections import defaultdict
from pathlib import Path

from ..atomic import atomic_write_bytes
from ..loop.config import RunConfig

EXCLUDE = ("export",)  # exports are rebuilt from a run on demand; they do not travel


class SweepFailed(Exception):
    """Some runs of a sweep failed; `failures` maps run directory -> error text."""

    def __init__(self, failures: dict[Path, str]):
        super().__init__("; ".join(f"{p.name}: {e}" for p, e in failures.items()))
        self.failures = failures


def pack_run(path: Path) -> bytes:
    """A run directory as a gzipped tar archive of its files (paths relative to the run)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for p in sorted(Path(path).rglob("*")):
            rel = p.relative_to(path)
            if p.is_file() and rel.parts[0] not in EXCLUDE and not p.name.startswith("."):
                tar.add(p, arcname=rel.as_posix())
    return buf.getvalue()


def unpack_run(data: bytes, path: Path) -> None:
    """Write the files of a packed run into `path`, each atomically; files not in the archive stay."""
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        for member in tar.getmembers():
            rel = Path(member.name)
            if not member.isfile() or rel.is_absolute() or ".." in rel.parts:
                continue
            atomic_write_bytes(Path(path) / rel, tar.extractfile(member).read())


def _round0(spec: RunConfig, threads: int) -> bytes:
    """Round 0 of `spec`'s seed: the field on the random initial pool (no selection yet: the
    strategy is each run's own). Its directory is a donor that share_round0 copies files from, never
    a run of the sweep (share_round0 writes the sweep run's own config), so its 1 round is stored nowhere."""
    import torch

    from ..loop.controller import run

    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        run(dataclasses.replace(spec, output=out, rounds=1, progress=False))
        return pack_run(out)


def _advance(spec: RunConfig, state: bytes | None, round0: bytes | None, rounds: int, threads: int) -> bytes:
    """`spec`'s run after `rounds` rounds, from its packed state (or, for its first task, from its
    seed's round 0). The run keeps `spec.rounds` as its rounds and stops after `rounds` of them
    (controller.run's stop_after): its config.json is the sweep's from the first task on, and a
    resume never meets a run stored with fewer rounds than it asks (docs/architecture.md#run-directory)."""
    import torch

    from ..loop.controller import run
    from .compare import share_round0

    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        target = dataclasses.replace(spec, output=out, progress=False)
        if state is not None:
            unpack_run(state, out)
        else:
            donor = dataclasses.replace(spec, output=Path(tmp) / "round0")
            unpack_run(round0, donor.output)
            share_round0(donor, target)
        run(target, resume=True, stop_after=rounds)
        return pack_run(out)


def connect(address: str | None) -> None:
    """Join the Ray cluster at `address` ("auto", "ray://HOST:PORT"), or start a local one; an
    already initialised Ray (e.g. `ray.init` by the caller) is used as it is."""
    import ray

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)


def run_sweep_ray(specs: list[RunConfig], address: str | None, cpus_per_run: float, gpus_per_run: float, console=None) -> list[Path]:
    """Run every spec (resolved, outputs on the driver) as a Ray task graph; returns the run
    directories. Raises SweepFailed after the other runs finished if any run failed."""
    import ray
    from rich.progress import Progress

    from ..loop.controller import finished_rounds
    from .compare import check_runs

    check_runs(specs)  # a stored run whose config is not this sweep's is refused, as the local backend does
    connect(address)
    options = dict(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=3)
    round0_task = ray.remote(**options)(_round0)
    advance_task = ray.remote(**options)(_advance)
    threads = max(1, int(cpus_per_run))

    # The graph: per run, one task per round still to do, each on the previous one's result.
    round0_refs: dict[tuple, object] = {}
    pending: dict[object, tuple[RunConfig, int]] = {}  # task -> (run, rounds it completes)
    todo = defaultdict(int)
    for spec in specs:
        done = finished_rounds(spec.output)
        state = ray.put(pack_run(spec.output)) if done else None
        # A fresh run's first task takes round 0 from its seed's round-0 task and goes on to round 1.
        for k in range(done + 1 if done else min(2, spec.rounds), spec.rounds + 1):
            if state is None:
                key = (spec.granularity, spec.seed)
                if key not in round0_refs:
                    round0_refs[key] = round0_task.remote(spec, threads)
                state = advance_task.remote(spec, None, round0_refs[key], k, threads)
            else:
                state = advance_task.remote(spec, state, None, k, threads)
            pending[state] = (spec, k)
            todo[spec.output] += 1

    failures: dict[Path, str] = {}
    with Progress(disable=console is None, console=console) as bar:
        task = bar.add_task("sweep on ray", total=sum(todo.values()))
        runs_done = sum(1 for s in specs if s.output not in todo)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            spec, k = pending.pop(ready[0])
            try:
                data = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001 - the task's own error, re-raised by Ray
                cause = getattr(e, "cause", None) or e
                failures.setdefault(spec.output, f"{type(cause).__name__}: {cause}".splitlines()[0])
                bar.advance(task)
                continue
            unpack_run(data, spec.output)
            runs_done += k == spec.rounds
            bar.update(task, advance=1, description=f"sweep on ray: {runs_done}/{len(specs)} runs, {len(failures)} failed")
    if failures:
        raise SweepFailed(failures)
    return [s.output for s in specs]
