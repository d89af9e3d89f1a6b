"""`semal-plugin suite`: the bootstrap over seeds and the area under the curve on hand-made curves
with known answers, the suite's scenes and development list (and what a resumed suite may change),
and a suite of two tiny scenes end to end through the CLI, then resumed."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest

from semal_plugin.cli.main import main
from semal_plugin.errors import InputError
from semal_plugin.experiments.report import RunResult, fraction_to_reach
from semal_plugin.experiments.suite_report import (
    area_under_curve,
    distinct_resamples,
    first_reach,
    interval,
    suite_report,
    suite_scene_block,
)
from semal_plugin.experiments.suite import SuiteConfig, parse_scene, parse_scenes, resolve_suite, write_suite_config

FRACTIONS = [0.05, 0.10, 0.15, 0.20]


def metrics(miou, fractions=FRACTIONS, name="room"):
    return {"dataset": {"name": name},
            "rounds": [{"round": k, "labelled_fraction": f, "miou": m} for k, (f, m) in enumerate(zip(fractions, miou))]}


def runs(strategy, curves, fractions=FRACTIONS):
    return [RunResult(strategy, seed, "superpixel", metrics(c, fractions)) for seed, c in enumerate(curves)]


RANDOM = [0.5, 0.6, 0.7, 0.8]


# --- the area under the curve -------------------------------------------------------------------

def test_auc_of_a_linear_curve_is_its_value_at_the_middle_of_the_budget():
    x = np.array([0.05, 0.09, 0.15, 0.2])  # uneven rounds: the trapezoid is exact on a line
    assert area_under_curve(x, 0.3 + 2 * x) == pytest.approx(0.3 + 2 * 0.125)
    # Rows are seeds; by hand: x 0, 1, 3 and mIoU 0, 1, 1 -> (0.5 + 2) / 3.
    rows = area_under_curve(np.array([[0, 1, 3], [0, 1, 3]]), np.array([[0, 1, 1], [1, 1, 1]]))
    np.testing.assert_allclose(rows, [2.5 / 3, 1.0])
    assert area_under_curve(np.array([0.05]), np.array([0.4])) == pytest.approx(0.4)  # one round: its mIoU


def test_auc_interval_of_three_seeds_is_their_range_and_holds_the_mean():
    # Three seeds of lines 0.30 / 0.35 / 0.42 + 2x: AUCs 0.55, 0.60, 0.67. With 3 seeds the all-lowest
    # resample has probability 1/27 > 2.5%, so the 95% interval is exactly [lowest, highest].
    x = np.array(FRACTIONS)
    block = suite_scene_block(runs("random", [list(c + 2 * x) for c in (0.30, 0.35, 0.42)]))
    r = block["strategies"]["random"]
    np.testing.assert_allclose(r["auc_per_seed"], [0.55, 0.60, 0.67])
    assert r["auc"] == pytest.approx(np.mean([0.55, 0.60, 0.67]))
    np.testing.assert_allclose(r["auc_interval"], [0.55, 0.67])
    assert distinct_resamples(3) == 10 and distinct_resamples(5) == 126


# --- labels to match Random, with its bootstrap ---------------------------------------------------

def test_first_reach_is_fraction_to_reach_row_by_row():
    rng = np.random.default_rng(3)
    f = np.sort(rng.uniform(0, 0.3, (400, 5)), 1)
    m = rng.uniform(0.2, 0.9, (400, 5))
    m[::3] = np.sort(m[::3], 1)  # monotone rows too
    target = rng.uniform(0.2, 0.95, 400)
    target[::7] = m[::7, 2]  # reached exactly at a round
    got = first_reach(f, m, target)
    want = [fraction_to_reach(fi, mi, t) for fi, mi, t in zip(f, m, target)]
    np.testing.assert_allclose(got, [np.inf if w is None else w for w in want])
    assert np.isinf(got).any() and np.isfinite(got).any()


def test_identical_seeds_give_zero_width_intervals():
    block = suite_scene_block(runs("random", [RANDOM] * 3) + runs("coreset", [[0.5, 0.7, 0.9, 0.95]] * 3))
    for name, x in (("random", 0.20), ("coreset", 0.125)):
        e = block["strategies"][name]
        assert e["labels_to_match_random"] == pytest.approx(x)
        assert e["labels_interval"] == pytest.approx([x, x]) and e["never_share"] == 0
        assert e["auc_interval"] == pytest.approx([e["auc"], e["auc"]])
        assert e["paired_with_random"]


def test_an_interval_with_never_known_answer():
    # Seed A reaches Random's 0.8 at 10%, seed B never. Resamples: AA (1/4) 10%, AB (1/2) the mean
    # curve 0.5, 0.7, 0.75, 0.8 reaches it at 20%, BB (1/4) never: the interval is [10%, never] and
    # holds the point estimate, 20%.
    block = suite_scene_block(runs("random", [RANDOM] * 2) + runs("entropy", [[0.5, 0.8, 0.85, 0.9], [0.5, 0.6, 0.65, 0.7]]))
    e = block["strategies"]["entropy"]
    assert e["labels_to_match_random"] == pytest.approx(0.20)
    assert e["labels_interval"][0] == pytest.approx(0.10) and e["labels_interval"][1] is None
    assert e["never_share"] == pytest.approx(0.25, abs=0.02)
    report = suite_report([{"name": "room", "spec": "room:0", "role": "held_out", "results": runs("random", [RANDOM] * 2)
                            + runs("entropy", [[0.5, 0.8, 0.85, 0.9], [0.5, 0.6, 0.65, 0.7]])}])
    from semal_plugin.experiments.suite_report import suite_md

    md = suite_md(report)
    assert "| Entropy | 20.00% | [10.00%, never] |" in md
    assert 'an upper bound "never" means at least 2.5% of the resamples never reach it' in md
    assert "10 for 3 seeds; here 3 for 2 seeds" in md and "its interval is coarse" in md
    assert json.loads(json.dumps(report))["scenes"]["room"]["strategies"]["entropy"]["labels_interval"] == [pytest.approx(0.1), None]


def _exact_quantile(values: list[float], q: float) -> float:
    """The inverted-cdf quantile of equally likely values."""
    v = np.sort(values)
    return float(v[int(np.ceil(q * len(v))) - 1])


def test_the_bootstrap_matches_the_exact_distribution_over_every_resample():
    # Four seeds: all 4^4 = 256 ordered resamples, each recomputing Random's target and the
    # strategy's fraction with the scalar fraction_to_reach on the resample's mean curves. The
    # 10,000-resample bounds must lie between the exact 1.5% and 3.5% (96.5% and 98.5%) quantiles.
    rng = np.random.default_rng(7)
    rand = np.sort(rng.uniform(0.4, 0.8, (4, 4)), 1)
    strat = np.sort(rng.uniform(0.4, 0.9, (4, 4)), 1)
    frac = np.array(FRACTIONS) + rng.uniform(-0.004, 0.004, (4, 4))
    results = [RunResult("random", s, "superpixel", metrics(list(rand[s]), list(frac[s]))) for s in range(4)]
    results += [RunResult("viewal", s, "superpixel", metrics(list(strat[s]), list(frac[s] * 1.01))) for s in range(4)]
    e = suite_scene_block(results)["strategies"]["viewal"]
    exact, aucs = [], area_under_curve(frac * 1.01, strat)
    for idx in itertools.product(range(4), repeat=4):
        i = list(idx)
        x = fraction_to_reach(frac[i].mean(0) * 1.01, strat[i].mean(0), rand[i].mean(0)[-1])
        exact.append(np.inf if x is None else x)
    lo, hi = e["labels_interval"]
    lo, hi = np.inf if lo is None else lo, np.inf if hi is None else hi
    assert _exact_quantile(exact, 0.015) <= lo <= _exact_quantile(exact, 0.035)
    assert _exact_quantile(exact, 0.965) <= hi <= _exact_quantile(exact, 0.985)
    assert e["never_share"] == pytest.approx(np.mean(np.isinf(exact)), abs=0.02)
    means = [aucs[list(idx)].mean() for idx in itertools.product(range(4), repeat=4)]
    assert _exact_quantile(means, 0.015) <= e["auc_interval"][0] <= _exact_quantile(means, 0.035)
    assert _exact_quantile(means, 0.965) <= e["auc_interval"][1] <= _exact_quantile(means, 0.985)
    assert interval(np.array([1.0, np.inf, 2.0, 3.0] * 10)) == (1.0, np.inf)  # an infinite sample is a bound, not nan


# --- the summary over held-out scenes -------------------------------------------------------------

def test_the_summary_counts_held_out_scenes_only():
    held = runs("random", [RANDOM] * 3) + runs("entropy", [[0.5, 0.8, 0.85, 0.9]] * 3) \
        + runs("maxmin_classbal", [[0.5, 0.7, 0.9, 0.95]] * 3)
    dev = runs("random", [RANDOM] * 3) + runs("entropy", [[0.5, 0.8, 0.85, 0.9]] * 3) \
        + runs("maxmin_classbal", [[0.5, 0.55, 0.6, 0.65]] * 3)  # never on the development scene: not in the summary
    report = suite_report([{"name": "dev", "spec": "room:2", "role": "development", "results": dev},
                           {"name": "held", "spec": "void:0", "role": "held_out", "results": held},
                           {"name": "later", "spec": "room:1", "role": "held_out", "results": None}])
    assert report["held_out"] == ["held"] and report["development"] == ["dev"] and report["pending"] == ["later"]
    s = report["summary"]
    # Best baseline on "held": Entropy at 10% (Random 20%); maxmin_classbal reaches at 12.5%: 1.25x.
    assert s["maxmin_classbal"]["worst_ratio_to_best_baseline"] == pytest.approx(1.25)
    assert s["maxmin_classbal"]["worst_ratio_scene"] == "held" and not s["maxmin_classbal"]["worst_ratio_never"]
    assert s["entropy"]["worst_ratio_to_best_baseline"] == pytest.approx(1.0)
    assert s["random"]["worst_ratio_to_best_baseline"] == pytest.approx(2.0)
    # Identical seeds: the best's interval is its point, so only the best itself lies in it.
    assert [s[n]["labels_within_best"] for n in ("random", "entropy", "maxmin_classbal")] == [0, 1, 0]
    # AUC by hand (trapezoid over equal steps): Entropy 2.35 / 3, maxmin_classbal 2.325 / 3.
    assert s["maxmin_classbal"]["worst_auc_gap_to_best_baseline"] == pytest.approx((2.325 - 2.35) / 3)
    assert [s[n]["auc_within_best"] for n in ("random", "entropy", "maxmin_classbal")] == [0, 1, 0]
    from semal_plugin.experiments.suite_report import suite_md

    md = suite_md(report)
    assert "## dev: development (in-sample)" in md and "## held: held out" in md
    assert "## Summary over the held-out scenes (held)" in md
    assert "| MaxMin class-balanced (ours) | 1 of 1 | 0 of 1 | 0 of 1 | 1.25× (held) | -0.83 (held) |" in md
    assert "Not finished yet (run the suite again to go on): later." in md


# --- scenes, development, resume ------------------------------------------------------------------

def test_scene_specs(tmp_path):
    assert parse_scene("room:2").key() == ("synthetic", None, 2, False) and parse_scene("room:2").name == "room2"
    assert parse_scene("void").key() == ("synthetic", None, 0, True) and parse_scene("void").name == "void0"
    s = parse_scene(f"replica:{tmp_path}")
    assert (s.name, s.data, s.data_path) == (tmp_path.name, "replica", str(tmp_path.resolve()))
    assert parse_scene(f"office=scannet:{tmp_path}").name == "office"
    for bad, message in (
        ("kitchen:/x", "--scenes: unknown scene 'kitchen:/x'; a scene is room:N"),
        ("room:x", "--scenes room:x: room:N takes a scene seed N"),
        ("replica:/nonexistent/scene", "--scenes replica:/nonexistent/scene: /nonexistent/scene does not exist"),
        ("room", "--scenes: unknown scene 'room'"),
    ):
        with pytest.raises(InputError, match="^" + re.escape(message)):
            parse_scene(bad)
    for bad, message in ((["room:0", "room:0"], "names the scene 'room0' twice"),
                         (["room:0", "other=room:0"], "lists one scene twice: other=room:0"),
                         (["runs=room:0"], "'runs' cannot name a scene's folder"),
                         ([], "--scenes needs at least one scene")):
        with pytest.raises(InputError, match=re.escape(message)):
            parse_scenes(bad)


def test_a_resumed_suite_keeps_its_development_list_and_its_scenes(tmp_path):
    out = tmp_path / "suite"
    fresh = SuiteConfig(output=out, scenes=["room:0", "void"], development=["room:0"])
    scenes, dev = resolve_suite(fresh)
    assert [s.name for s in scenes] == ["room0", "void0"] and dev == ["room0"]
    write_suite_config(out, scenes, dev)
    # Not given: the stored ones; given equal (by name or spec, in any order): the same.
    assert resolve_suite(SuiteConfig(output=out)) == (scenes, ["room0"])
    assert resolve_suite(SuiteConfig(output=out, scenes=["void:0", "room:0"], development=["room0"])) == (scenes, ["room0"])
    # Scenes may be added (after the stored ones), never dropped, renamed or changed.
    added, _ = resolve_suite(SuiteConfig(output=out, scenes=["room:0", "void", "room:1"]))
    assert [s.name for s in added] == ["room0", "void0", "room1"]
    where = out / "suite-config.json"
    for config, message in (
        (SuiteConfig(output=out, development=["void0"]), f"--development contradicts the suite in {where} (stored: room0)"),
        (SuiteConfig(output=out, development=[]), "--development contradicts the suite"),
        (SuiteConfig(output=out, scenes=["room:0"]), "--scenes leaves out the scene 'void0' (void) of the suite"),
        (SuiteConfig(output=out, scenes=["room:0", "void0=void:1"]), "--scenes void0=void:1 contradicts the suite"),
        (SuiteConfig(output=out, development=["office"]), "--development office: not a scene of this suite (its scenes: room0, void0)"),
    ):
        with pytest.raises(InputError, match="^" + re.escape(message)):
            resolve_suite(config)


# --- end to end -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def second_scene(tmp_path_factory) -> Path:
    from semal_plugin.scene.synthetic import generate_synthetic

    return generate_synthetic(tmp_path_factory.mktemp("second") / "room_b", seed=1, width=64, height=48, num_frames=40)


def cli(args) -> int:
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def files(path: Path) -> dict:
    return {p.relative_to(path): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(path.rglob("*")) if p.is_file()}


def test_a_suite_of_two_tiny_scenes_end_to_end_then_resumed(tiny_scene_dir, second_scene, tmp_path):
    out = tmp_path / "suite"
    common = ["--model", "hash_grid", "--preset", "tiny", "--model-config.steps", "5", "--superpixels", "20", "--rounds", "2",
              "--strategies", "random", "entropy", "--seeds", "0", "1", "--output", out, "--no-progress"]
    assert cli(["suite", "--scenes", f"a=replica:{tiny_scene_dir}", f"replica:{second_scene}", "--development", "a", *common]) == 0
    report = json.loads((out / "suite.json").read_text())
    assert list(report["scenes"]) == ["a", "room_b"] and report["development"] == ["a"] and report["held_out"] == ["room_b"]
    assert [report["scenes"][n]["role"] for n in ("a", "room_b")] == ["development", "held_out"]
    for name in ("a", "room_b"):
        reduction = json.loads((out / name / "reduction.json").read_text())  # each scene's folder is a compare output
        block = report["scenes"][name]
        for strategy in ("random", "entropy"):
            e = block["strategies"][strategy]
            assert e["labels_to_match_random"] == reduction["strategies"][strategy]["fraction_to_match_random"]
            # The AUC from the run directories, by numpy's trapezoid on each seed's metrics.json.
            aucs = []
            for seed in (0, 1):
                rows = json.loads((out / name / "runs" / f"superpixel-{strategy}-seed{seed}" / "metrics.json").read_text())["rounds"]
                x, y = [r["labelled_fraction"] for r in rows], [r["miou"] for r in rows]
                aucs.append(np.trapezoid(y, x) / (x[-1] - x[0]))
            np.testing.assert_allclose(e["auc_per_seed"], aucs)
            assert e["auc_interval"][0] <= e["auc"] <= e["auc_interval"][1]
    md = (out / "suite.md").read_text()
    assert "## a: development (in-sample)" in md and "## room_b: held out" in md
    assert "## Summary over the held-out scenes (room_b)" in md
    stored = json.loads((out / "suite-config.json").read_text())
    assert [s["name"] for s in stored["scenes"]] == ["a", "room_b"] and stored["development"] == ["a"]

    # Resumed without --scenes or --development: the stored suite, every finished run reused as it is.
    before = {p: v for p, v in files(out).items() if "runs" in p.parts}
    assert cli(["suite", *common]) == 0
    assert {p: v for p, v in files(out).items() if "runs" in p.parts} == before
    assert json.loads((out / "suite.json").read_text()) == report
