"""PoolStats from a real trained field: the pixel-subset estimator against scoring every pixel."""

import dataclasses

import numpy as np
import pytest
import torch

from semal_plugin.scene import load_scene
from semal_plugin.field import get_adapter
from semal_plugin.loop.regions import SeedsParams, superpixel_regions
from semal_plugin.loop.scoring import pixel_entropy, score_pool

NEEDS = frozenset({"entropy", "features", "centroids", "class_probs"})


@pytest.fixture(scope="module")
def scored(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    cls = get_adapter("semantic_nerf")
    field = cls.create(scene, dataclasses.replace(cls.preset("tiny"), steps=60), torch.device("cpu"), 0)
    labels = scene.labels[scene.train_ids].astype(np.int64)
    labels[:, :, scene.image_size[0] // 2 :] = -1  # half the image labelled: entropy varies over the pool
    field.fit(scene, labels, progress=False)
    # ~20 superpixels per 64x48 frame: ~150 pixels each, so 32 pixels are a real subsample.
    regions = superpixel_regions(scene.images[scene.train_ids], SeedsParams(superpixels=20))
    labelled = np.zeros(regions.num_regions, bool)
    full = score_pool(field, scene, regions, labelled, NEEDS, pixels_per_region=None)
    est = score_pool(field, scene, regions, labelled, NEEDS, pixels_per_region=32, seed=3)
    # The reference: every pixel's entropy from whole rendered frames, summed per region.
    s1, s2 = np.zeros(regions.num_regions), np.zeros(regions.num_regions)
    probs = np.zeros((regions.num_regions, scene.num_classes))
    for j, frame in enumerate(scene.train_ids):
        logits = field.render_frame(scene, int(frame)).logits
        ent = pixel_entropy(logits).numpy().astype(np.float64)
        s1 += np.bincount(regions.maps[j].ravel(), ent, minlength=regions.num_regions)
        s2 += np.bincount(regions.maps[j].ravel(), ent**2, minlength=regions.num_regions)
        np.add.at(probs, regions.maps[j].ravel(), torch.softmax(logits.float(), -1).numpy())
    mean = s1 / regions.sizes
    std = np.sqrt(np.maximum(s2 / regions.sizes - mean**2, 0.0))
    return regions, full, est, mean, std, probs / regions.sizes[:, None]


def test_full_scoring_is_the_mean_over_every_pixel_of_the_rendered_frames(scored):
    regions, full, _, mean, _, probs = scored
    np.testing.assert_allclose(full.entropy, mean, atol=1e-4)
    np.testing.assert_allclose(full.class_probs, probs, atol=1e-5)  # the region's mean pixel softmax
    np.testing.assert_allclose(full.class_probs.sum(1), 1.0, atol=1e-5)


def test_subset_estimator_agrees_with_every_pixel(scored):
    """The estimator's stated tolerance (stats.sample_region_pixels): a region's mean entropy from
    m = 32 of its n pixels, drawn without replacement, lies within 4 standard errors
    sigma / sqrt(m) * sqrt((n - m) / (n - 1)) of the full mean; and the centroids, a mean of
    back-projected points, stay close to the full ones."""
    regions, full, est, mean, std, _ = scored
    n = regions.sizes.astype(np.float64)
    assert np.median(n) > 64  # the estimator actually subsamples
    m = np.minimum(n, 32)
    se = std / np.sqrt(m) * np.sqrt(np.maximum(n - m, 0) / np.maximum(n - 1, 1))
    err = np.abs(est.entropy - full.entropy)
    assert np.all(err <= 4 * se + 1e-6), (err / np.maximum(se, 1e-12)).max()
    exact = n <= 32  # regions no larger than the subset are scored exactly
    np.testing.assert_allclose(est.entropy[exact], full.entropy[exact], atol=1e-5)
    rank = lambda a: np.argsort(np.argsort(a))  # noqa: E731
    assert np.corrcoef(rank(est.entropy), rank(full.entropy))[0, 1] > 0.95  # the ranking strategies use (0.98 here)
    spread = np.linalg.norm(full.centroids.max(0) - full.centroids.min(0))
    off = np.linalg.norm(est.centroids - full.centroids, axis=1)
    assert np.quantile(off, 0.95) < 0.08 * spread  # 0.037 here: small against the distances max-min compares
    assert est.features.shape == full.features.shape
    assert est.class_probs.shape == full.class_probs.shape
