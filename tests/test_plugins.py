"""The extension story as a third party lives it: separate distributions under tests/plugins/,
installed with pip into a folder of their own, found through their entry points by the real
`semal-plugin` console script (the venv itself stays untouched).

- semal_tiny_field: a trainable adapter (`tiny_field`, preset `mini` only) subclassing
  semal_plugin.VolumetricField with its own config dataclass, and a plain FieldModel (`voxel_grid`,
  the template of docs/extending.md, neither TrainsInSteps nor ExportsOnnx);
- semal_tiny_strategy: a strategy (`entropy_round_robin`) on semal_plugin.PoolStats;
- semal_broken_plugin: an adapter (`broken_field`) whose module raises ImportError.
"""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from semal_plugin.plugins import ADAPTER_GROUP, STRATEGY_GROUP, available

TESTS = Path(__file__).resolve().parent
PLUGINS = TESTS / "plugins"
PACKAGES = ("semal_tiny_field", "semal_tiny_strategy", "semal_broken_plugin")
EXE = Path(sys.executable).parent / "semal-plugin"


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Path:
    """A folder the three plugin distributions are pip-installed into (offline: no index, no build
    isolation, the venv's setuptools builds them). Built from copies, so that the in-tree build's
    build/ and *.egg-info stay out of tests/plugins/."""
    root = tmp_path_factory.mktemp("plugins")
    src = root / "src"
    for name in PACKAGES:
        shutil.copytree(PLUGINS / name, src / name, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = root / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "--disable-pip-version-check",
         "-q", "--target", str(target), *(str(src / name) for name in PACKAGES)],
        check=True, capture_output=True, text=True,
    )
    return target


def env_with(site: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [env.get("PYTHONPATH")])])
    return env


def cli(site: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([str(EXE), *map(str, args)], capture_output=True, text=True, env=env_with(site), timeout=300)


def run_args(scene_dir, out, model="tiny_field", preset="mini", strategy="entropy_round_robin", rounds=2):
    return ["run", "--model", model, "--preset", preset, "--strategy", strategy, "--data", "replica", "--data-path", scene_dir,
            "--rounds", rounds, "--superpixels", 40, "--output", out, "--no-progress"]


@pytest.fixture(scope="session")
def installed(site) -> dict:
    """What a fresh interpreter sees with the plugins on its path: entry points and the mini preset."""
    code = (
        "import json, dataclasses;"
        "from semal_plugin.plugins import available;"
        "from semal_plugin.field import get_adapter;"
        "print(json.dumps({'adapters': sorted(available('semal_plugin.adapters')),"
        " 'strategies': sorted(available('semal_plugin.strategies')),"
        " 'presets': sorted(get_adapter('tiny_field').presets),"
        " 'mini': dataclasses.asdict(get_adapter('tiny_field').preset('mini'))}))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env_with(site), check=True)
    return json.loads(res.stdout)


def test_plugins_are_found_through_their_entry_points_only_where_installed(installed):
    assert {"tiny_field", "voxel_grid", "broken_field", "semantic_nerf", "hash_grid", "onnx"} <= set(installed["adapters"])
    assert {"entropy_round_robin", "maxmin"} <= set(installed["strategies"])
    assert installed["presets"] == ["mini"]  # its own preset names, not the built-ins' tiny/fast/paper
    assert installed["mini"]["hidden"] == 32 and installed["mini"]["steps"] == 80
    # This interpreter (the venv without the folder on its path) sees none of them.
    assert not {"tiny_field", "voxel_grid", "broken_field"} & set(available(ADAPTER_GROUP))
    assert "entropy_round_robin" not in available(STRATEGY_GROUP)


@pytest.mark.parametrize("package", ["semal_tiny_field", "semal_tiny_strategy"])
def test_plugins_import_only_the_extension_api(package):
    """`from semal_plugin import X` with X in semal_plugin.__all__; nothing from its submodules."""
    import semal_plugin

    used = set()
    for path in (PLUGINS / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith("semal_plugin.") for a in node.names), path
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("semal_plugin"):
                assert node.module == "semal_plugin" and node.level == 0, (path, node.module)
                used |= {a.name for a in node.names}
    assert used and used <= set(semal_plugin.__all__), used


def test_third_party_field_and_strategy_run_the_loop(site, installed, tiny_scene_dir, tmp_path):
    out = tmp_path / "run"
    res = cli(site, *run_args(tiny_scene_dir, out), "--model-config.hidden", 24)
    assert res.returncode == 0, res.stderr
    rounds = json.loads((out / "metrics.json").read_text())["rounds"]
    assert [r["round"] for r in rounds] == [0, 1]
    assert rounds[0]["labelled_fraction"] < rounds[1]["labelled_fraction"] and all(0 <= r["miou"] <= 1 for r in rounds)
    config = json.loads((out / "config.json").read_text())
    assert (config["model"], config["preset"], config["strategy"]) == ("tiny_field", "mini", "entropy_round_robin")
    # --model-config.* flags are the plugin's own config fields; the others keep the preset's values.
    assert installed["mini"]["hidden"] != 24 and config["model_config"] == installed["mini"] | {"hidden": 24}
    # The strategy's round robin: a round's picks spread over the training frames in turn.
    maps = np.load(out / "regions.npz")["maps"]
    selected = np.load(out / "rounds/0/selected.npy")
    frames = np.array([int(np.flatnonzero((maps == r).any(axis=(1, 2)))[0]) for r in selected])
    k, n = len(selected), len(maps)
    assert k == rounds[1]["labelled_regions"] - rounds[0]["labelled_regions"] > 0
    assert np.bincount(frames, minlength=n).tolist() == [k // n + (f < k % n) for f in range(n)]
    assert (np.load(out / "pool.npz")["round_of"][selected] == 1).all()


def test_a_plugin_that_fails_to_import_is_one_line_and_exit_2(site, tiny_scene_dir, tmp_path):
    res = cli(site, *run_args(tiny_scene_dir, tmp_path / "broken", "broken_field", "mini"))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "broken_field" in lines[0] and "ImportError" in lines[0], res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert not (tmp_path / "broken").exists()


def test_the_built_in_adapters_work_beside_a_broken_plugin(site, tiny_scene_dir, tmp_path):
    out = tmp_path / "run"
    res = cli(site, *run_args(tiny_scene_dir, out, "semantic_nerf", "tiny", "maxmin", 1))
    assert res.returncode == 0, res.stderr
    assert [r["round"] for r in json.loads((out / "metrics.json").read_text())["rounds"]] == [0]


def check_lines(res: subprocess.CompletedProcess) -> dict[str, str]:
    """check name -> PASS/FAIL from the one line per check of check-adapter / check-strategy."""
    return dict((m[1], m[0]) for m in re.findall(r"^(PASS|FAIL) (\w+): ", res.stdout, re.M))


def test_the_contract_suites_accept_the_installed_plugins(site):
    """`semal-plugin check-adapter` / `check-strategy` (the shipped suites) on the third-party plugins."""
    res = cli(site, "check-adapter", "tiny_field")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert check_lines(res) == {name: "PASS" for name in (
        "loads_under_its_name", "config_is_a_frozen_dataclass", "presets_are_config_instances",
        "seed_decides_the_weights_and_fit_continues", "render_shapes_and_finite_values", "save_then_load_renders_bit_for_bit",
        "a_loaded_field_trains_on_exactly", "labels_spread_to_unlabelled_pixels", "onnx_export_renders_in_onnx",
    )}, res.stdout
    assert res.stdout.strip().splitlines()[-1] == "tiny_field: 9 of 9 checks passed"
    res = cli(site, "check-strategy", "entropy_round_robin")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    lines = check_lines(res)
    assert len(lines) == 10 and set(lines.values()) == {"PASS"} and "a_missing_need_is_a_value_error" in lines, res.stdout


def test_the_broken_plugin_fails_the_loading_check_by_name(site):
    res = cli(site, "check-adapter", "broken_field")
    assert res.returncode == 1, res.stdout + res.stderr
    assert check_lines(res) == {"loads_under_its_name": "FAIL"}, res.stdout
    line = next(x for x in res.stdout.splitlines() if x.startswith("FAIL"))
    assert "broken_field" in line and "ImportError" in line and "Traceback" not in res.stdout + res.stderr


def test_bench_train_times_fit_for_a_field_that_does_not_train_in_steps(site, tiny_scene_dir):
    """voxel_grid is a plain FieldModel (no prepare_training/train_steps): bench train times its fit."""
    args = ["bench", "train", "--model", "voxel_grid", "--preset", "tiny", "--steps", 4, "--device", "cpu",
            "--data", "replica", "--data-path", tiny_scene_dir]
    res = cli(site, *args, "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["timed"] == "fit" and out["steps"] == 4 and out["rays_per_s"] > 0 and out["samples_per_ray"] == 16
    assert "gflops" not in out  # no FLOP count for a network the bench does not know
    res = cli(site, *args)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert "voxel_grid does not train in steps (TrainsInSteps): timed one fit of 4 steps" in res.stdout
    # A VolumetricField is TrainsInSteps: its steps are timed alone.
    res = cli(site, "bench", "train", "--model", "tiny_field", "--preset", "mini", "--steps", 3, "--device", "cpu",
              "--data", "replica", "--data-path", tiny_scene_dir, "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["timed"] == "train_steps"
