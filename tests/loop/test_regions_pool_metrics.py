"""Regions (SEEDS invariants, cache), the labelled pool, the oracle, and the metrics on known answers."""

import numpy as np
import pytest

from semal_plugin.errors import InputError
from semal_plugin.loop.metrics import compute_metrics, confusion_matrix
from semal_plugin.loop.oracle import GroundTruthOracle
from semal_plugin.loop.pool import LabelledPool
from semal_plugin.loop.regions import Regions, SeedsParams, cached_regions, image_regions, seeds_superpixels, superpixel_regions
from semal_plugin.loop.stats import sample_region_pixels


def _images(n=3, h=120, w=160, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    ims = (rng.random((n, h, w, 3)) * 255).astype(np.uint8)
    return np.stack([cv2.GaussianBlur(im, (9, 9), 3) for im in ims])


def test_seeds_partition_invariants():
    ims = _images()
    regions = superpixel_regions(ims, SeedsParams(superpixels=300))
    maps = regions.maps
    assert maps.shape == ims.shape[:3] and maps.dtype == np.int32
    # every pixel in exactly one region, ids global and contiguous per frame in frame order
    assert regions.sizes.sum() == maps.size
    assert (regions.sizes > 0).all()
    for f in range(len(ims)):
        ids = np.unique(maps[f])
        assert (regions.frames[ids] == f).all()
        assert np.array_equal(ids, np.arange(ids[0], ids[-1] + 1))
    # SEEDS reaches close to the paper's 300 per image at 160x120 (levels adapted)
    per_frame = np.bincount(regions.frames)
    assert (np.abs(per_frame - 300) <= 15).all(), per_frame


def test_seeds_respects_strong_edges():
    im = np.zeros((60, 80, 3), np.uint8)
    im[:, 40:] = 255
    lab = seeds_superpixels(im, SeedsParams(superpixels=40))
    # superpixels follow the black/white edge: almost no pixel sits on the minority side of its region
    left = np.bincount(lab[:, :40].ravel(), minlength=lab.max() + 1)
    right = np.bincount(lab[:, 40:].ravel(), minlength=lab.max() + 1)
    assert np.minimum(left, right).sum() < 0.02 * lab.size


def test_regions_cache_round_trip(tmp_path):
    ims = _images(n=2, h=36, w=48)
    a = cached_regions(ims, "superpixel", SeedsParams(superpixels=50), tmp_path)
    files = list(tmp_path.glob("seeds-48x36-2-*.npz"))
    assert len(files) == 1
    b = cached_regions(ims, "superpixel", SeedsParams(superpixels=50), tmp_path)
    assert np.array_equal(a.maps, b.maps) and b.granularity == "superpixel"
    c = cached_regions(ims, "superpixel", SeedsParams(superpixels=20), tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2 and c.num_regions < a.num_regions


def test_image_regions():
    r = image_regions(4, 5, 6)
    assert r.num_regions == 4 and (r.sizes == 30).all() and np.array_equal(r.frames, np.arange(4))


def test_regions_reject_non_contiguous_ids(tmp_path):
    with pytest.raises(ValueError):
        Regions(np.array([[[0, 2]], [[1, 1]]]), "superpixel")
    bad = tmp_path / "r.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="r.npz"):
        Regions.load(bad)


def test_pool_save_load_and_errors(tmp_path):
    pool = LabelledPool(10)
    pool.add(np.array([3, 7]), 0)
    pool.add(np.array([1]), 1)
    pool.save(tmp_path / "pool.npz")
    back = LabelledPool.load(tmp_path / "pool.npz")
    assert back == pool
    assert back.round_of.tolist() == [-1, 1, -1, 0, -1, -1, -1, 0, -1, -1]
    with pytest.raises(ValueError):
        pool.add(np.array([3]), 2)  # already labelled
    with pytest.raises(ValueError):
        pool.add(np.array([4, 4]), 2)  # twice
    with pytest.raises(ValueError):
        pool.add(np.array([10]), 2)  # out of range
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left no temporary behind


def test_oracle_label_maps_and_fraction():
    maps = np.array([[[0, 0, 1], [0, 1, 1]], [[2, 2, 2], [3, 3, 3]]], np.int32)
    gt = np.array([[[5, 5, 6], [-1, 6, 6]], [[1, 1, 1], [2, -1, 2]]], np.int16)
    regions = Regions(maps, "superpixel")
    oracle = GroundTruthOracle(gt, regions)
    pool = LabelledPool(4)
    pool.add(np.array([0, 3]), 0)
    lm = oracle.label_maps(pool)
    assert lm.tolist() == [[[5, 5, -1], [-1, -1, -1]], [[-1, -1, -1], [2, -1, 2]]]
    # labellable pixels: 10 non-void; region 0 holds 2, region 3 holds 2
    assert oracle.labelled_fraction(pool) == pytest.approx(4 / 10)


def test_metrics_known_answer():
    gt = np.array([0, 0, 1, 1, -1, 2, 2])
    pred = np.array([0, 1, 1, 1, 0, 2, 0])
    m = compute_metrics(gt, pred, 4)
    # class 0: tp 1, fp 1 (the 2 predicted 0), fn 1 -> 1/3; class 1: tp 2, fp 1 -> 2/3; class 2: 1/2; class 3 absent -> NaN
    assert m.per_class_iou[:3] == pytest.approx([1 / 3, 2 / 3, 1 / 2])
    assert np.isnan(m.per_class_iou[3])
    assert m.miou == pytest.approx((1 / 3 + 2 / 3 + 1 / 2) / 3)
    assert m.accuracy == pytest.approx(4 / 6)  # the void pixel does not count
    assert confusion_matrix(gt, pred, 4).sum() == 6


def test_metrics_predicted_but_absent_class_counts_as_zero():
    m = compute_metrics(np.array([0, 0]), np.array([0, 1]), 2)
    assert m.per_class_iou.tolist() == [0.5, 0.0] and m.miou == pytest.approx(0.25)


def test_pixel_subset_estimator_agrees_with_full_means():
    rng = np.random.default_rng(0)
    maps = np.repeat(np.arange(40, dtype=np.int32), 256).reshape(4, 40, 64)  # 40 regions of 256 pixels
    values = rng.normal(size=maps.shape) + maps  # region r has mean ~r
    f, r, c, reg = sample_region_pixels(maps, 40, 32, np.random.default_rng(1))
    assert np.bincount(reg, minlength=40).tolist() == [32] * 40
    est = np.bincount(reg, values[f, r, c], minlength=40) / 32
    full = np.bincount(maps.ravel(), values.ravel(), minlength=40) / 256
    # standard error sigma/sqrt(m)*sqrt((n-m)/(n-1)) = 1/sqrt(32)*0.94 ~ 0.166: stay within 4 sigma
    assert np.abs(est - full).max() < 4 * 0.166
    f2, *_ = sample_region_pixels(maps, 40, None, np.random.default_rng(1))
    assert len(f2) == maps.size
