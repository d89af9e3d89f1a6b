"""Runs at the edges: no held-out frames, resuming with more rounds or on another device, a
display that does not answer."""

import json

import numpy as np
import pytest

from semal_plugin.cli.main import main
from semal_plugin.scene.synthetic import generate_synthetic
from semal_plugin.tools.viewer import display_problem


def cli(*args):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def strict_json(path):
    """JSON as the standard defines it: NaN and Infinity are refused."""
    return json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{path} holds {c}"))


def run_args(scene, out, rounds, *extra):
    return ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "random", "--data", "replica", "--data-path",
            scene, "--superpixels", "20", "--rounds", rounds, "--output", out, "--no-progress", "--model-config.steps", "5", *extra]


def test_a_scene_without_test_views_reports_null_not_nan(tmp_path):
    scene = generate_synthetic(tmp_path / "two", seed=0, width=32, height=24, num_frames=2)  # 1 train, 0 test frames
    out = tmp_path / "run"
    assert cli(*run_args(scene, out, 2)) == 0
    rounds = strict_json(out / "metrics.json")["rounds"]
    assert [r["miou"] for r in rounds] == [None, None] and [r["accuracy"] for r in rounds] == [None, None]


def test_resume_with_more_rounds_equals_a_longer_run_and_ignores_the_stored_device(tiny_scene_dir, tmp_path):
    short, full = tmp_path / "short", tmp_path / "full"
    assert cli(*run_args(tiny_scene_dir, short, 2)) == 0
    assert cli(*run_args(tiny_scene_dir, full, 3)) == 0
    # A run started on a GPU machine: its stored device must not trap it here.
    config = json.loads((short / "config.json").read_text())
    (short / "config.json").write_text(json.dumps(config | {"device": "cuda"}))
    assert cli("run", "--resume", short, "--rounds", "3", "--no-progress") == 0
    a, b = strict_json(short / "metrics.json")["rounds"], strict_json(full / "metrics.json")["rounds"]
    assert [r["labelled_regions"] for r in a] == [r["labelled_regions"] for r in b]
    assert [r["miou"] for r in a] == pytest.approx([r["miou"] for r in b], abs=1e-9)
    assert np.array_equal(np.load(short / "pool.npz")["round_of"], np.load(full / "pool.npz")["round_of"])
    assert strict_json(short / "config.json")["rounds"] == 3


def test_view_with_a_display_that_does_not_answer_gives_instructions(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":97")  # no X server listens there
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert "DISPLAY=:97 is set, but no X server answers there" in display_problem()
    monkeypatch.delenv("DISPLAY")
    assert "DISPLAY and WAYLAND_DISPLAY are unset" in display_problem()


def test_eval_stride_evaluates_every_nth_test_frame(tiny_scene_dir, tmp_path):
    import torch

    from semal_plugin.adapters.hash_grid import HashGridField
    from semal_plugin.loop.config import working_scene
    from semal_plugin.loop.metrics import evaluate
    from semal_plugin.loop.rundir import RunDir

    out = tmp_path / "run"
    assert cli(*run_args(tiny_scene_dir, out, 1, "--eval-stride", "3")) == 0
    metrics = strict_json(out / "metrics.json")
    scene = working_scene(RunDir(out).read_config())
    frames = scene.test_ids[::3]
    assert len(frames) < len(scene.test_ids) and metrics["dataset"]["frames"]["test"] == len(frames)
    field = HashGridField.load(RunDir(out).checkpoint(0), torch.device("cpu"))
    row = metrics["rounds"][0]
    assert row["miou"] == pytest.approx(evaluate(field, scene, frames)["miou"], abs=1e-12)
    assert row["miou"] != pytest.approx(evaluate(field, scene, scene.test_ids)["miou"], abs=1e-9)
    assert row["eval_seconds"] > 0


def test_scene_frames_puts_that_many_frames_on_the_loop_with_replicas_split():
    from semal_plugin.loop.config import RunConfig, working_scene

    scene = working_scene(RunConfig(model="hash_grid", preset="tiny", scene_frames=20).resolved())
    # Replica's split (semal_plugin.scene.replica): every 5th frame trains, the one 2 after it tests.
    assert len(scene.train_ids) == 4 and len(scene.test_ids) == 4
    assert scene.image_size == (80, 60)  # the tiny preset's working width, from the 320x240 room
