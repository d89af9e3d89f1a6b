"""The run directory's config.json: the resolved model config in it, round trips, older runs."""

import dataclasses
import json

import numpy as np
import pytest

from semal_plugin.cli.main import main
from semal_plugin.errors import InputError
from semal_plugin.field import get_adapter
from semal_plugin.loop.config import RunConfig
from semal_plugin.loop.pool import LabelledPool
from semal_plugin.loop.rundir import RunDir, open_run
from semal_plugin.tools.export import export_run


def cli(*args):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


@pytest.fixture(scope="module")
def tiny_run(tiny_scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("rundir") / "run"
    code = cli("run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "random", "--data", "replica",
               "--data-path", tiny_scene_dir, "--rounds", "2", "--superpixels", "30", "--output", out, "--no-progress",
               "--model-config.steps", "7", "--model-config.image-width", "32")
    assert code == 0
    return out


def test_config_json_holds_the_resolved_model_config(tiny_run):
    stored = json.loads((tiny_run / "config.json").read_text())
    tiny = dataclasses.asdict(get_adapter("hash_grid").preset("tiny"))
    # every option of the model is stored; the two overridden ones with their new values
    assert set(stored["model_config"]) == set(tiny)
    assert stored["model_config"]["steps"] == 7 and stored["model_config"]["image_width"] == 32
    assert {k: v for k, v in stored["model_config"].items() if k not in ("steps", "image_width")} == {
        k: (list(v) if isinstance(v, tuple) else v) for k, v in tiny.items() if k not in ("steps", "image_width")
    }
    config = RunDir(tiny_run).read_config()
    assert RunConfig.from_json(config.to_json()) == config
    # the working size is the model's: 32 px wide, the aspect ratio of the 64x48 scene kept
    assert json.loads((tiny_run / "metrics.json").read_text())["dataset"]["image_size"] == [32, 24]


def test_a_run_directory_from_before_the_model_config_still_opens(tiny_run, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    for p in tiny_run.rglob("*"):
        if p.is_file():
            dst = old / p.relative_to(tiny_run)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(p.read_bytes())
    stored = json.loads((old / "config.json").read_text())
    legacy = {k: v for k, v in stored.items() if k != "model_config"} | {"downscale": 2.0, "output": str(old)}
    (old / "config.json").write_text(json.dumps(legacy))
    run = open_run(old, device="cpu")
    # the preset's config at the width the run worked at (its regions'), as it resolved then
    assert run.config.model_config == dataclasses.replace(get_adapter("hash_grid").preset("tiny"), image_width=32)
    assert run.scene.image_size == (32, 24)
    out = export_run(old, out_dir=tmp_path / "export", device="cpu", progress=False)
    assert (out / "points.ply").is_file() and (out / "cameras.ply").is_file()


def _selections(tmp_path, initial, *selected):
    """A run directory holding only initial.npy and rounds/<k>/selected.npy (check_selections reads no more)."""
    rd = RunDir(tmp_path / "run")
    rd.path.mkdir()
    rd.save_ids(rd.initial_path, np.asarray(initial))
    for k, ids in enumerate(selected):
        rd.round_dir(k).mkdir(parents=True)
        if ids is not None:  # a round without selected.npy (the last round) is skipped, later ones are read
            rd.save_ids(rd.selected_path(k), np.asarray(ids))
    return rd


def test_stored_selections_are_checked_in_pool_order_and_the_file_named(tmp_path):
    """check_selections is the pool's own rule (LabelledPool.add) with the file that breaks it named."""
    rd = _selections(tmp_path, [0, 3], [5, 1], None, [2])
    rd.check_selections(6)  # 0, 3 | 5, 1 | (none) | 2: a valid pool of 6 regions
    pool = LabelledPool(6)
    for k, p in enumerate((rd.initial_path, rd.selected_path(0), rd.selected_path(2))):
        pool.add(rd.load_ids(p), k)  # the pool takes the same files
    with pytest.raises(InputError, match=r"selected.npy: region id 5 is not one of the run's 5 regions \(0..4\)"):
        rd.check_selections(5)
    cases = [
        (([0, 7], [1]), r"initial.npy: region id 7 is not one of the run's 6 regions"),
        (([0], [-1]), r"rounds/0/selected.npy: region id -1 is not one"),
        (([0], [1, 1]), r"rounds/0/selected.npy: region id 1 is listed twice"),
        (([0, 3], [2], None, [3]), r"rounds/2/selected.npy: region id 3 was labelled in an earlier step already"),
        (([0], [[1, 2]]), r"rounds/0/selected.npy: a selection file holds a list of region ids, got an array of shape \(1, 2\)"),
    ]
    for i, (files, message) in enumerate(cases):
        (tmp_path / str(i)).mkdir()
        bad = _selections(tmp_path / str(i), *files)
        with pytest.raises(InputError, match=message):
            bad.check_selections(6)
