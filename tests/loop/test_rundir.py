"""The run directory's config.json: the resolved model config in it, round trips, older runs."""

import dataclasses
import json

import pytest

from semal_plugin.cli.main import main
from semal_plugin.field import get_adapter
from semal_plugin.loop.config import RunConfig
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
