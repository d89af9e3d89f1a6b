"""The research tools beside the results they back (docs/results/tools/, cited by docs/results.md):
each runs as its usage line says on a tiny sweep made here, and gives figures in their ranges."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from semal_plugin.cli.main import main

TOOLS = Path(__file__).resolve().parents[2] / "docs" / "results" / "tools"


def tool(name: str, *args) -> list[dict]:
    """The tool's JSON lines, run as a user runs it (python FILE ARGS...)."""
    out = subprocess.run([sys.executable, str(TOOLS / f"{name}.py"), *map(str, args)], check=True, capture_output=True, text=True)
    return [json.loads(line) for line in out.stdout.splitlines()]


@pytest.fixture(scope="module")
def sweep(tiny_scene_dir, tmp_path_factory) -> Path:
    """A sweep directory as `compare` lays it out: two rounds of maxmin and of random, seed 0."""
    root = tmp_path_factory.mktemp("sweep")
    for strategy in ("maxmin", "random"):
        with pytest.raises(SystemExit) as e:
            main([str(a) for a in ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", strategy, "--data", "replica",
                                   "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "2", "--no-progress",
                                   "--model-config.steps", "5", "--output", root / "runs" / f"superpixel-{strategy}-seed0"]])
        assert e.value.code == 0
    return root


def test_analyse_selection_gives_one_line_per_strategy(sweep):
    rows = {r["strategy"]: r for r in tool("analyse_selection", sweep)}
    assert set(rows) == {"maxmin", "random"}
    for r in rows.values():
        assert 0 <= r["rare_pixel_share"] <= 1 and 0 < r["mean_purity"] <= 1
        labelled, rare = r["rare_classes_labelled"].split("/")
        assert 0 <= float(labelled) <= int(rare)


def test_maxmin_term_scales_are_quantiles_of_normalised_terms(sweep):
    (r,) = tool("maxmin_term_scales", sweep / "runs" / "superpixel-maxmin-seed0")
    assert set(r) == {"u_unlabelled_q10_50_90", "d_f_to_nearest_labelled", "d_s_to_nearest_labelled"}
    for q in r.values():
        assert q == sorted(q) and 0 <= q[0] and q[-1] <= 1  # normalised: in [0, 1]
    assert r["u_unlabelled_q10_50_90"][-1] > 0


def test_maxmin_diameter_reproduces_the_runs_picks_first(sweep):
    (r,) = tool("maxmin_diameter", sweep / "runs" / "superpixel-maxmin-seed0")
    assert r["picks_are_the_runs"] is True and r["k"] >= 1
    for block in ("features", "spatial"):
        assert 0.5 <= r[f"diameter_over_2r_{block}"] <= 1  # 2r bounds the diameter, at most twice it
    assert 0 <= r["picks_changed_by_the_true_diameter"] <= 1


def test_the_exact_diameter_is_the_largest_pairwise_distance():
    spec = importlib.util.spec_from_file_location("maxmin_diameter", TOOLS / "maxmin_diameter.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rng = np.random.default_rng(0)
    for x in (rng.normal(size=(300, 5)), rng.uniform(size=(2500, 3)) * [1, 5, 0.1]):  # 2500: more than one chunk
        assert module.diameter(x) == pytest.approx(pdist(x).max(), rel=1e-9)


def test_each_tool_without_arguments_prints_its_usage():
    for name in ("analyse_selection", "maxmin_term_scales", "maxmin_diameter"):
        out = subprocess.run([sys.executable, str(TOOLS / f"{name}.py")], capture_output=True, text=True)
        assert out.returncode == 1 and f"docs/results/tools/{name}.py" in out.stderr


def test_label_propagation_scores_every_round_of_the_chosen_runs(sweep):
    rows = tool("label_propagation", sweep, "random")
    assert [(r["strategy"], r["round"]) for r in rows] == [("random", 0), ("random", 1)]
    assert rows[0]["labelled_fraction"] < rows[1]["labelled_fraction"]
    for r in rows:
        assert all(0 <= r[f"{part}_{m}"] <= 1 for part in ("train_unlabelled", "train", "test") for m in ("accuracy", "miou"))
        # Given pixels are the ground truth, so all training pixels agree at least as well as the unlabelled ones.
        assert r["train_accuracy"] >= r["train_unlabelled_accuracy"]


def test_label_propagation_table_is_the_mean_of_its_rows(sweep):
    rows = tool("label_propagation", sweep, "random")
    out = subprocess.run([sys.executable, str(TOOLS / "label_propagation.py"), str(sweep), "random", "--table"],
                         check=True, capture_output=True, text=True).stdout.splitlines()
    assert len(out) == 2 + len(rows)  # header, rule, one line per round (one seed here: std 0)
    cells = out[3].split("|")
    assert cells[1].strip() == "random" and cells[2].strip() == "1"
    assert cells[6].strip() == f"{100 * rows[1]['train_unlabelled_miou']:.2f} (0.00)"  # cells: '', strategy, round, seeds, fraction, accuracy, mIoU
