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
