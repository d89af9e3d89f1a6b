"""`compare --backend ray` on a real local Ray instance: the same report as the local backend, a
worker killed mid-run does not lose the sweep, a failing run is reported by name, a stored run of
another config is refused, and a task keeps the sweep's rounds in config.json."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import pytest
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.experiments.compare import SweepConfig, compare, sweep_specs
from semal_plugin.experiments.ray_sweep import SweepFailed, _advance, _round0, pack_run, run_sweep_ray, unpack_run
from semal_plugin.loop.controller import finished_rounds

from extras import extra

ray = extra("ray", "ray")
import psutil  # noqa: E402 - in the [test] extra: finds the worker process to kill


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def sweep(scene: Path, out: Path, backend: str, strategies=("random", "coreset")) -> SweepConfig:
    from semal_plugin.field import get_adapter

    tiny = get_adapter("hash_grid").preset("tiny")

    return SweepConfig(model="hash_grid", preset="tiny", model_config=dataclasses.replace(tiny, steps=20), data="replica",
                       data_path=scene, superpixels=20, rounds=3, strategies=list(strategies), seeds=[0], output=out,
                       progress=False, backend=backend)


def reduction(out: Path) -> dict:
    return json.loads((out / "reduction.json").read_text())


@pytest.fixture(scope="module")
def local_report(tiny_scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "sweep"
    compare(sweep(tiny_scene_dir, out, "local"), console=_Quiet())
    return out


def _Quiet():
    return Console(file=io.StringIO())


def test_pack_and_unpack_round_trip_every_file_but_exports(tmp_path):
    run = tmp_path / "run"
    (run / "rounds" / "0").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    (run / "rounds" / "0" / "field.ckpt").write_bytes(os.urandom(1000))
    (run / "export" / "round0").mkdir(parents=True)
    (run / "export" / "round0" / "points.ply").write_bytes(b"ply")
    dst = tmp_path / "copy"
    (dst).mkdir()
    (dst / "kept.txt").write_text("mine")
    unpack_run(pack_run(run), dst)
    files = {p.relative_to(dst).as_posix(): p.read_bytes() for p in dst.rglob("*") if p.is_file()}
    assert files == {"config.json": b"{}", "rounds/0/field.ckpt": (run / "rounds/0/field.ckpt").read_bytes(), "kept.txt": b"mine"}


def test_the_ray_backend_reports_what_the_local_one_does(tiny_scene_dir, tmp_path, local_report):
    out = tmp_path / "sweep"
    compare(sweep(tiny_scene_dir, out, "ray"), console=_Quiet())
    assert reduction(out) == reduction(local_report)
    for name in ("superpixel-random-seed0", "superpixel-coreset-seed0"):
        rounds = json.loads((out / "runs" / name / "metrics.json").read_text())["rounds"]
        assert len(rounds) == 3 and (out / "runs" / name / "rounds" / "2" / "field.ckpt").is_file()


def test_a_worker_killed_mid_run_does_not_lose_the_sweep(tiny_scene_dir, tmp_path, local_report):
    out = tmp_path / "sweep"
    killed = []

    def kill_one_worker():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for p in psutil.Process().children(recursive=True):  # this test's own Ray instance only
                try:
                    cmdline = p.cmdline()
                except psutil.Error:
                    continue
                if any("ray::_advance" in part for part in cmdline):
                    time.sleep(0.5)  # inside the task's work
                    os.kill(p.pid, signal.SIGKILL)
                    killed.append(p.pid)
                    return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    compare(sweep(tiny_scene_dir, out, "ray"), console=_Quiet())
    killer.join()
    assert killed, "no worker ran an _advance task to kill"
    assert reduction(out) == reduction(local_report)


def test_a_failing_run_is_reported_by_name_while_the_others_finish(tiny_scene_dir, tmp_path):
    out = tmp_path / "sweep"
    broken = out / "runs" / "superpixel-coreset-seed0"
    # A damaged run directory: one finished round, but its checkpoint is gone.
    broken.mkdir(parents=True)
    spec = sweep(tiny_scene_dir, out, "local")
    compare_first = SweepConfig(**{**spec.__dict__, "strategies": ["coreset"], "rounds": 1})
    compare(compare_first, console=_Quiet())
    (broken / "rounds" / "0" / "field.ckpt").unlink()
    with pytest.raises(SweepFailed) as e:
        compare(sweep(tiny_scene_dir, out, "ray"), console=_Quiet())
    assert list(e.value.failures) == [broken] and "field" in e.value.failures[broken]
    rounds = json.loads((out / "runs" / "superpixel-random-seed0" / "metrics.json").read_text())["rounds"]
    assert len(rounds) == 3


def specs(config: SweepConfig):
    return [s.resolved() for s in sweep_specs(config.base().resolved(), config.strategies, config.seeds, config.granularities, config.output)]


def test_a_task_stores_the_sweeps_rounds_from_the_first_round_on(tiny_scene_dir, tmp_path):
    # The tasks themselves, called here without Ray: each advances the run by a round, and the
    # run's config.json holds the sweep's 3 rounds throughout (a resume never lowers them).
    (spec,) = specs(sweep(tiny_scene_dir, tmp_path / "sweep", "ray", strategies=["coreset"]))
    state = _advance(spec, None, _round0(spec, 1), 2, 1)
    run = tmp_path / "run"
    unpack_run(state, run)
    assert finished_rounds(run) == 2 and json.loads((run / "config.json").read_text())["rounds"] == 3
    assert (run / "rounds" / "1" / "selected.npy").is_file()
    unpack_run(_advance(spec, state, None, 3, 1), run)
    assert finished_rounds(run) == 3 and json.loads((run / "config.json").read_text())["rounds"] == 3


def test_the_ray_backend_refuses_a_stored_run_of_another_config(tiny_scene_dir, tmp_path, local_report):
    import shutil

    out = tmp_path / "sweep"
    shutil.copytree(local_report, out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    changed = sweep(tiny_scene_dir, out, "ray")
    changed.model_config = dataclasses.replace(changed.model_config, steps=21)
    stored = out / "runs" / "superpixel-random-seed0" / "config.json"
    with pytest.raises(InputError, match="^" + re.escape(f"{stored}: model_config.steps is 20, this sweep asks for 21; use another --output")):
        run_sweep_ray(specs(changed), None, 1.0, 0.0)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
