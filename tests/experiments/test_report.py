import json

import numpy as np
import pytest
from rich.console import Console

from semal_plugin.errors import InputError
from semal_plugin.experiments.report import RunResult, fraction_to_reach, load_results, rich_table, write_report

FRACTIONS = [0.05, 0.10, 0.15, 0.20]


def metrics(miou, fractions=FRACTIONS, name="room0"):
    return {
        "dataset": {"name": name},
        "rounds": [
            {"round": k, "labelled_regions": 10 * (k + 1), "labelled_fraction": f, "miou": m,
             "per_class_iou": {"wall": m, "cup": None}, "accuracy": m, "train_seconds": 1.0,
             "score_seconds": 0.1, "select_seconds": 0.01}
            for k, (f, m) in enumerate(zip(fractions, miou))
        ],
    }


def runs(strategy, curves, granularity="superpixel", fractions=FRACTIONS):
    return [RunResult(strategy, seed, granularity, metrics(c, fractions)) for seed, c in enumerate(curves)]


def basic_results():
    return (
        runs("random", [[0.5, 0.6, 0.7, 0.8]] * 3)
        + runs("entropy", [[0.5, 0.8, 0.85, 0.9]] * 3)  # reaches 0.8 exactly at round 1
        + runs("coreset", [[0.5, 0.7, 0.9, 0.95]] * 3)  # crosses between rounds 1 and 2
        + runs("viewal", [[0.5, 0.55, 0.6, 0.7]] * 3)  # never
    )


def test_fraction_to_reach_known_answers():
    f = np.array(FRACTIONS)
    assert fraction_to_reach(f, np.array([0.5, 0.8, 0.85, 0.9]), 0.8) == pytest.approx(0.10)
    # 0.7 -> 0.9 between 10% and 15%: 0.8 is half way, 12.5%.
    assert fraction_to_reach(f, np.array([0.5, 0.7, 0.9, 0.95]), 0.8) == pytest.approx(0.125)
    assert fraction_to_reach(f, np.array([0.5, 0.6, 0.61, 0.7]), 0.8) is None
    assert fraction_to_reach(f, np.array([0.85, 0.9, 0.9, 0.9]), 0.8) == pytest.approx(0.05)  # round 0
    # A non-monotone curve: the first crossing counts (0.6 -> 0.9 between 5% and 10%).
    assert fraction_to_reach(f, np.array([0.6, 0.9, 0.7, 0.95]), 0.75) == pytest.approx(0.075)


def test_reduction_json_schema_and_values(tmp_path):
    red = write_report(basic_results(), tmp_path)
    on_disk = json.loads((tmp_path / "reduction.json").read_text())
    assert on_disk == json.loads(json.dumps(red))
    s = on_disk["strategies"]
    assert set(s) == {"random", "entropy", "coreset", "viewal"}
    for entry in s.values():
        assert {"fraction_to_match_random", "miou", "std", "fractions"} <= set(entry)
        assert len(entry["miou"]) == len(entry["std"]) == len(entry["fractions"]) == 4
    assert s["random"]["fraction_to_match_random"] == pytest.approx(0.20)
    assert s["entropy"]["fraction_to_match_random"] == pytest.approx(0.10)
    assert s["entropy"]["reduction"] == pytest.approx(2.0)
    assert s["coreset"]["fraction_to_match_random"] == pytest.approx(0.125)
    assert s["viewal"]["fraction_to_match_random"] is None
    assert on_disk["random_final_miou"] == pytest.approx(0.8)
    assert on_disk["scene"] == "room0"
    md = (tmp_path / "reduction.md").read_text()
    assert "| Entropy | 10.00% | 2.00× |" in md
    assert "| CoreSet | 12.50% |" in md
    assert "| Random | 20.00% | 1.00× |" in md
    assert "ViewAL never reaches Random's final mIoU 80.00%" in md  # the null is explained
    # Without the ablation variants or a second granularity, those tables are not written.
    assert not (tmp_path / "ablation.md").exists()
    assert not (tmp_path / "granularity.md").exists()


def test_curves_png_is_valid(tmp_path):
    write_report(basic_results(), tmp_path)
    data = (tmp_path / "curves.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 300
    assert img.std() > 5  # not a blank canvas


def test_mean_and_std_over_seeds(tmp_path):
    seeds = [[0.50, 0.60, 0.70, 0.80], [0.52, 0.66, 0.72, 0.82], [0.54, 0.63, 0.74, 0.86]]
    fr = [[0.05, 0.10, 0.15, 0.20], [0.051, 0.099, 0.152, 0.2], [0.049, 0.101, 0.148, 0.2]]
    results = [RunResult("random", s, "superpixel", metrics(c, f)) for s, (c, f) in enumerate(zip(seeds, fr))]
    red = write_report(results, tmp_path)
    r = red["strategies"]["random"]
    a = np.array(seeds)
    np.testing.assert_allclose(r["miou"], a.mean(0))
    np.testing.assert_allclose(r["std"], np.sqrt(((a - a.mean(0)) ** 2).mean(0)))  # population std
    np.testing.assert_allclose(r["fractions"], np.array(fr).mean(0))
    red1 = write_report(results, tmp_path, ddof=1)
    np.testing.assert_allclose(red1["strategies"]["random"]["std"], a.std(0, ddof=1))
    # A seed that finished fewer rounds cuts the curve to the rounds every seed finished.
    short = results + [RunResult("random", 9, "superpixel", metrics([0.5, 0.6]))]
    assert len(write_report(short, tmp_path)["strategies"]["random"]["miou"]) == 2


def test_ablation_table_only_with_variants(tmp_path):
    results = basic_results() + runs("maxmin", [[0.5, 0.9, 0.93, 0.95], [0.5, 0.92, 0.95, 0.96]])
    results += runs("entropy_spatial", [[0.5, 0.91, 0.94, 0.95]] * 2)
    write_report(results, tmp_path)
    md = (tmp_path / "ablation.md").read_text()
    lines = [line for line in md.splitlines() if line.startswith("|")]
    header = next(line for line in lines if line.startswith("| Entropy | Feature | Spatial"))
    assert "Batch 1 | Batch 2 | Batch 3" in header and "Batch 0" not in header
    row = next(line for line in lines if "MaxMin" in line)
    assert row.startswith("| ✓ | ✓ | ✓ |")
    # maxmin batch 1: mean 0.91, population std 0.01 -> "91.00 (1.00)", the best of the column.
    assert "**91.00 (1.00)**" in row
    es = next(line for line in lines if "Entropy+Spatial" in line)
    assert es.startswith("| ✓ |  | ✓ |") and "**91.00 (0.00)**" in es  # a tie: both bold
    coreset = next(line for line in lines if "CoreSet" in line)
    assert coreset.startswith("|  | ✓ |  |") and "70.00 (0.00)" in coreset
    ef = next(line for line in lines if "Entropy+Feature" in line)
    assert ef.count("–") == 3  # not run: dashes


def test_granularity_table_only_with_both(tmp_path):
    results = basic_results() + runs("random", [[0.45, 0.55, 0.65, 0.75], [0.47, 0.57, 0.67, 0.77]], "image")
    red = write_report(results, tmp_path)
    md = (tmp_path / "granularity.md").read_text()
    assert "| Method | Batch 0 | Batch 1 | Batch 2 | Batch 3 |" in md
    assert "| Image | 46.00 (1.00) | 56.00 (1.00) | 66.00 (1.00) | 76.00 (1.00) |" in md
    assert "| Superpixel | **50.00 (0.00)** |" in md
    assert "Entropy" not in md  # only strategies run at both granularities
    assert set(red["by_granularity"]) == {"image", "superpixel"}
    assert red["granularity"] == "superpixel"
    assert red["by_granularity"]["image"]["strategies"]["random"]["fraction_to_match_random"] == pytest.approx(0.2)
    # The image block has no entropy runs; the superpixel block (top level) keeps its numbers.
    assert red["strategies"]["entropy"]["fraction_to_match_random"] == pytest.approx(0.10)


def test_missing_random_gives_null_with_note(tmp_path):
    red = write_report(runs("entropy", [[0.5, 0.8]]), tmp_path)
    e = red["strategies"]["entropy"]
    assert e["fraction_to_match_random"] is None and "no Random runs" in e["note"]


def test_load_results_round_trip_and_errors(tmp_path):
    for i, (strategy, seed) in enumerate([("random", 0), ("maxmin", 1)]):
        d = tmp_path / f"run{i}"
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"strategy": strategy, "seed": seed, "granularity": "superpixel"}))
        (d / "metrics.json").write_text(json.dumps(metrics([0.5, 0.6])))
    res = load_results([tmp_path / "run0", tmp_path / "run1"])
    assert [(r.strategy, r.seed, r.granularity) for r in res] == [("random", 0, "superpixel"), ("maxmin", 1, "superpixel")]
    assert res[1].metrics["rounds"][1]["miou"] == 0.6
    (tmp_path / "run1" / "metrics.json").write_text("{not json")
    with pytest.raises(InputError, match="metrics.json"):
        load_results([tmp_path / "run1"])
    with pytest.raises(InputError, match="config.json"):
        load_results([tmp_path / "nowhere"])
    with pytest.raises(InputError, match="seed 0"):
        write_report(runs("random", [[0.5]]) * 2, tmp_path)


def test_rich_table_renders(tmp_path):
    results = basic_results() + runs("random", [[0.45, 0.55, 0.65, 0.75]], "image")
    table = rich_table(write_report(results, tmp_path))
    console = Console(record=True, width=200)
    console.print(table)
    text = console.export_text()
    assert "Entropy" in text and "10.00%" in text and "never" in text and "image" in text
    assert table.row_count == 5


def test_spent_axis_report_when_runs_record_it(tmp_path):
    # Entropy buys void: it is shown twice the pixels it gets labelled, Random only 10% more.
    results = basic_results()
    for r in results:
        for m in r.metrics["rounds"]:
            m["spent_fraction"] = m["labelled_fraction"] * (2.0 if r.strategy == "entropy" else 1.1)
    write_report(results, tmp_path)
    spent = json.loads((tmp_path / "reduction_spent.json").read_text())
    assert spent["axis"] == "spent_fraction" and spent["random_final_fraction"] == pytest.approx(0.22)
    # Entropy reaches Random's final mIoU at round 1: 10% labelled, 20% spent.
    assert spent["strategies"]["entropy"]["fraction_to_match_random"] == pytest.approx(0.20)
    assert spent["strategies"]["entropy"]["reduction"] == pytest.approx(1.1)
    assert json.loads((tmp_path / "reduction.json").read_text())["strategies"]["entropy"]["reduction"] == pytest.approx(2.0)
    md = (tmp_path / "reduction_spent.md").read_text()
    assert md.startswith("# Annotation needed") and "Spent fraction" in md and "22.00% spent" in md
    # Runs without the spent figure (older runs) get no spent report.
    write_report(basic_results(), tmp_path / "old")
    assert not (tmp_path / "old" / "reduction_spent.json").exists()
