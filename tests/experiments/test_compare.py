"""`compare` reuses a stored run only where it is the run the sweep would start: the same config up
to what resuming may change (more rounds, device, progress, allow_partial) and where it lies."""

from __future__ import annotations

import dataclasses
import io
import json
import re
from pathlib import Path

import pytest
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.experiments.compare import SweepConfig, compare
from semal_plugin.field import get_adapter


def sweep(scene: Path, out: Path, rounds=2, steps=5, **changes) -> SweepConfig:
    cfg = dataclasses.replace(get_adapter("hash_grid").preset("tiny"), steps=steps)
    return SweepConfig(model="hash_grid", preset="tiny", model_config=cfg, data="replica", data_path=scene, superpixels=20,
                       rounds=rounds, strategies=["random"], seeds=[0], output=out, progress=False, **changes)


def files(path: Path) -> dict:
    return {p.relative_to(path): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(path.rglob("*")) if p.is_file()}


def quiet() -> Console:
    return Console(file=io.StringIO())


def test_a_sweep_reuses_its_own_runs_and_refuses_runs_of_another_config(tiny_scene_dir, tmp_path, monkeypatch):
    out = tmp_path / "sweep"
    run = out / "runs" / "superpixel-random-seed0"
    compare(sweep(tiny_scene_dir, out), quiet())
    before = files(out)

    # The same sweep, the scene named by a relative path from elsewhere: reused, nothing retrained.
    monkeypatch.chdir(tiny_scene_dir.parent)
    compare(sweep(Path(tiny_scene_dir.name), out, device="cpu"), quiet())
    assert {p: v for p, v in files(out).items() if p.parts[0] == "runs"} == {p: v for p, v in before.items() if p.parts[0] == "runs"}
    before = files(out)

    # Another config is another run: named by file and field, nothing written.
    for changed, message in (
        (sweep(tiny_scene_dir, out, steps=7), "model_config.steps is 5, this sweep asks for 7; use another --output"),
        (sweep(tiny_scene_dir, out, steps=7, retrain="warm"), "model_config.steps is 5, this sweep asks for 7 (and 1 more fields differ)"),
        (sweep(tiny_scene_dir, out, pixels_per_region=32), "pixels_per_region is null, this sweep asks for 32"),
        (sweep(tiny_scene_dir, out, rounds=1), "rounds is 2, this sweep asks for 1; a sweep adds rounds to its runs but never removes them"),
    ):
        with pytest.raises(InputError, match="^" + re.escape(f"{run / 'config.json'}: {message}")):
            compare(changed, quiet())
        assert files(out) == before

    # More rounds: the stored run goes on, and config.json says so.
    compare(sweep(tiny_scene_dir, out, rounds=3), quiet())
    assert json.loads((run / "config.json").read_text())["rounds"] == 3
    assert len(json.loads((run / "metrics.json").read_text())["rounds"]) == 3
    assert len(json.loads((out / "reduction.json").read_text())["strategies"]["random"]["miou"]) == 3


def test_a_sweep_refuses_an_output_that_is_a_run_a_folder_in_one_or_a_file(tiny_scene_dir, tmp_path):
    out = tmp_path / "sweep"
    compare(sweep(tiny_scene_dir, out), quiet())
    run = out / "runs" / "superpixel-random-seed0"
    before = files(out)
    for target, message in (
        (run, f"--output {run} holds a run (config.json), not a sweep"),
        (run / "rounds", f"--output {run / 'rounds'} lies inside the run {run}"),
        (run / "config.json", f"--output {run / 'config.json'}: is a file, not a sweep directory"),
    ):
        with pytest.raises(InputError, match="^" + re.escape(message)):
            compare(sweep(tiny_scene_dir, target), quiet())
    assert files(out) == before
