"""Void in the loop (docs/departures.md#void-aware-selection): what the oracles charge and reveal, the void estimate of
`--void-aware`, and a run on the void room that uses it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semal_plugin.loop.oracle import GroundTruthOracle, PersonOracle, spent_fraction
from semal_plugin.loop.pool import LabelledPool
from semal_plugin.loop.regions import Regions
from semal_plugin.loop.void import void_estimate


def _regions() -> Regions:
    # One 2x4 frame, four regions of two pixels each
    return Regions(np.array([[[0, 0, 1, 1], [2, 2, 3, 3]]]), "superpixel")


def test_oracles_charge_every_shown_pixel_and_report_void_per_region():
    regions = _regions()
    labels = np.array([[[4, -1, -1, -1], [2, 2, 0, -1]]])  # region 0 half void, 1 all void, 3 half
    pool = LabelledPool(regions.num_regions)
    pool.add(np.array([0, 1, 3]), 0)
    gt = GroundTruthOracle(labels, regions)
    assert spent_fraction(regions, pool) == pytest.approx(6 / 8)
    assert gt.labelled_fraction(pool) == pytest.approx(2 / 4)  # 2 of the 4 labellable pixels
    share = gt.void_share(pool)
    assert share[[0, 1, 3]] == pytest.approx([0.5, 1.0, 0.5]) and np.isnan(share[2])
    # A person's void / skip (-1) and not-yet-labelled (-2) pixels are void to the estimate too.
    person = np.array([[[4, -2, -1, -1], [2, 2, 0, 1]]])
    ps = PersonOracle(person, regions).void_share(pool)
    assert ps[[0, 1, 3]] == pytest.approx([0.5, 1.0, 0.0]) and np.isnan(ps[2])


def test_void_estimate_is_the_mean_of_the_nearest_labelled_regions():
    centroids = np.array([[0, 0, 0], [1, 0, 0], [10, 0, 0], [11, 0, 0], [0.4, 0, 0], [10.6, 0, 0], [np.nan] * 3])
    labelled = np.array([True, True, True, True, False, False, False])
    share = np.array([1.0, 0.5, 0.0, 0.25, np.nan, np.nan, np.nan])
    est = void_estimate(centroids, labelled, share, k=2)
    # labelled: their own share; 4 and 5: their two nearest labelled; 6 (no centroid): the mean
    assert est == pytest.approx([1.0, 0.5, 0.0, 0.25, 0.75, 0.125, 0.4375])
    assert (void_estimate(centroids, np.zeros(7, bool), np.full(7, np.nan)) == 0).all()
    # k larger than the labelled set: every labelled region counts
    assert void_estimate(centroids, labelled, share, k=50)[4] == pytest.approx(0.4375)


def test_void_aware_entropy_run_on_the_void_room(tmp_path):
    from semal_plugin.cli.main import main
    from semal_plugin.scene.synthetic import generate_synthetic

    scene = generate_synthetic(tmp_path / "room", seed=0, width=64, height=48, num_frames=40, void=True)
    out = tmp_path / "run"
    argv = ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "entropy", "--rounds", "2", "--data", "replica",
            "--data-path", str(scene), "--superpixels", "20", "--model-config.steps", "5", "--no-progress",
            "--void-aware", "--output", str(out)]  # fmt: skip
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    rounds = json.loads((out / "metrics.json").read_text())["rounds"]
    assert json.loads((out / "config.json").read_text())["void_aware"] is True
    for r in rounds:
        assert 0 < r["spent_fraction"] <= 1 and r["labelled_fraction"] > 0
    assert rounds[1]["spent_fraction"] > rounds[0]["spent_fraction"]
    assert (LabelledPool.load(out / "pool.npz").round_of == 1).any()  # round 1: the void-aware entropy's picks
