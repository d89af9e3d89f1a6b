"""The loop object (semal_plugin.loop.controller.Loop): its named steps in order, a step a subclass
extends, and the one list of what resuming may change."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.field import get_adapter
from semal_plugin.loop.config import RunConfig
from semal_plugin.loop.controller import RESUMABLE, Loop, finished_rounds, resumed, run


def tiny(scene, out, rounds=2) -> RunConfig:
    cfg = dataclasses.replace(get_adapter("hash_grid").preset("tiny"), steps=5)
    return RunConfig(model="hash_grid", model_config=cfg, strategy="random", data="replica", data_path=scene,
                     superpixels=20, rounds=rounds, output=out, progress=False)


class Recording(Loop):
    """The loop, recording its steps (as an extension would hook them)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.steps: list[str] = []

    def open(self):
        self.steps.append("open")
        super().open()

    def write(self):
        self.steps.append("write")
        super().write()

    def replay(self):
        self.steps.append("replay")
        super().replay()

    def round(self, k):
        self.steps.append(f"round {k}")
        super().round(k)

    def select(self, field, k, row):
        self.steps.append(f"select {k}")
        return super().select(field, k, row)


def test_the_steps_run_in_order_and_write_what_run_writes(tiny_scene_dir, tmp_path):
    loop = Recording(tiny(tiny_scene_dir, tmp_path / "a"), console=Console(quiet=True))
    assert loop.run() == tmp_path / "a"
    assert loop.steps == ["open", "write", "replay", "round 0", "select 0", "round 1"]
    run(tiny(tiny_scene_dir, tmp_path / "b"))
    a, b = (json.loads((tmp_path / d / "metrics.json").read_text())["rounds"] for d in "ab")
    assert [r["miou"] for r in a] == [r["miou"] for r in b] and finished_rounds(tmp_path / "a") == 2
    assert np.array_equal(np.load(tmp_path / "a" / "pool.npz")["round_of"], np.load(tmp_path / "b" / "pool.npz")["round_of"])

    # Resuming with a third round replays the two finished ones: round 1 selected nothing when it was
    # the last, so the replay makes its selection from its checkpoint; then round 2 trains.
    more = Recording(tiny(tiny_scene_dir, tmp_path / "a", rounds=3), resume=True, console=Console(quiet=True))
    more.run()
    assert more.steps == ["open", "write", "replay", "select 1", "round 2"]
    assert finished_rounds(tmp_path / "a") == 3 and json.loads((tmp_path / "a" / "config.json").read_text())["rounds"] == 3


def test_fewer_rounds_than_finished_is_refused_before_anything_is_written(tiny_scene_dir, tmp_path):
    run(tiny(tiny_scene_dir, tmp_path / "a", rounds=2))
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "a").rglob("*")}
    with pytest.raises(InputError, match="has 2 finished rounds; --rounds 1 would leave some out"):
        run(tiny(tiny_scene_dir, tmp_path / "a", rounds=1), resume=True)
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "a").rglob("*")} == before


def test_stop_after_finishes_some_rounds_and_config_json_keeps_every_round(tiny_scene_dir, tmp_path):
    # How the Ray backend advances a run a round per task (experiments/ray_sweep.py): the stored
    # rounds stay the run's target, so resume never has to lower them.
    a = tmp_path / "a"
    run(tiny(tiny_scene_dir, a, rounds=3), stop_after=2)
    assert finished_rounds(a) == 2 and json.loads((a / "config.json").read_text())["rounds"] == 3
    assert (a / "rounds" / "1" / "selected.npy").is_file()  # round 1 selected for round 2, as a 3-round run does

    # Fewer rounds than stored, though not fewer than finished: refused, nothing written.
    before = {p: p.stat().st_mtime_ns for p in a.rglob("*")}
    with pytest.raises(InputError, match="was started with 3 rounds and --resume only adds rounds: --rounds 2 would remove some"):
        run(tiny(tiny_scene_dir, a, rounds=2), resume=True)
    assert {p: p.stat().st_mtime_ns for p in a.rglob("*")} == before

    # Resumed, it goes on where it stopped and ends as a run that never stopped.
    more = Recording(tiny(tiny_scene_dir, a, rounds=3), resume=True, console=Console(quiet=True))
    more.run()
    assert more.steps == ["open", "write", "replay", "round 2"]
    run(tiny(tiny_scene_dir, tmp_path / "b", rounds=3))
    ra, rb = (json.loads((tmp_path / d / "metrics.json").read_text())["rounds"] for d in "ab")
    assert [r["labelled_regions"] for r in ra] == [r["labelled_regions"] for r in rb]
    assert [r["miou"] for r in ra] == pytest.approx([r["miou"] for r in rb], abs=1e-9)
    assert np.array_equal(np.load(a / "pool.npz")["round_of"], np.load(tmp_path / "b" / "pool.npz")["round_of"])
    with pytest.raises(ValueError, match="stop_after must be at least 1"):
        run(tiny(tiny_scene_dir, tmp_path / "c"), stop_after=0)
    assert not (tmp_path / "c").exists()


def test_resuming_changes_only_what_resumable_names():
    stored = RunConfig(model="hash_grid", strategy="maxmin", rounds=2, device="cuda", progress=True)
    back = resumed(stored, rounds=4, device="cpu", progress=False, allow_partial=True, output="elsewhere")
    assert (back.rounds, back.device, back.progress, back.allow_partial, back.output) == (4, "cpu", False, True, "elsewhere")
    assert (back.model, back.strategy) == ("hash_grid", "maxmin")
    assert set(RESUMABLE) == {"rounds", "device", "progress", "allow_partial"}
    with pytest.raises(ValueError, match="cannot change strategy"):
        resumed(stored, strategy="coreset")


def test_finished_rounds_counts_the_rows_of_metrics_json(tmp_path):
    assert finished_rounds(tmp_path / "nothing") == 0
    (tmp_path / "metrics.json").write_text(json.dumps({"dataset": {}, "rounds": [{"round": 0}, {"round": 1}]}))
    assert finished_rounds(tmp_path) == 2
