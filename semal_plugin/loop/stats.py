"""PoolStats: what strategies see of a trained field, one row per region; strategies see nothing else."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEEDS = frozenset({"entropy", "features", "centroids", "class_probs", "views"})


@dataclass
class ViewStats:
    """ViewAL's cross-view quantities (Siddiqui et al. 2020; semal_plugin.loop.view_stats), per region."""

    view_entropy: np.ndarray
    """[R] mean over the region of the pixel view entropy"""
    view_divergence: np.ndarray
    """[R] mean over the region of the pixel view divergence"""
    overlap: object
    """overlap[a, b] = fraction of region a's (sampled) pixels that project into region b of another
    frame and pass the occlusion test; a scipy.sparse CSR matrix [R, R], zero diagonal"""


@dataclass
class PoolStats:
    """Per-region arrays; a field is None when the strategy did not declare it needed it."""

    frames: np.ndarray
    """[R] training-frame position (0..n_train-1) of each region"""
    sizes: np.ndarray
    """[R] pixel count"""
    labelled: np.ndarray
    """[R] bool, already in the labelled pool"""
    entropy: np.ndarray | None = None
    """[R] mean pixel entropy -sum p log p (nats), paper Eq. 4"""
    features: np.ndarray | None = None
    """[R, F] mean rendered feature (logits by default)"""
    centroids: np.ndarray | None = None
    """[R, 3] mean back-projected point o + D(r) d, metres"""
    class_probs: np.ndarray | None = None
    """[R, C] mean pixel softmax: the field's class mix of the region"""
    views: ViewStats | None = None
    """ViewAL's cross-view statistics (semal_plugin.loop.view_stats)"""

    @property
    def num_regions(self) -> int:
        return int(self.frames.shape[0])

    def unlabelled_ids(self) -> np.ndarray:
        return np.flatnonzero(~self.labelled)


def sample_region_pixels(regions_maps: np.ndarray, num_regions: int, per_region: int | None, rng: np.random.Generator):
    """Pixels to score: all of them, or a seeded uniform subset of `per_region` pixels per region
    (all pixels of smaller regions). Returns (frame, row, col, region) index arrays.

    Estimator: the region means of entropy, features and points are then sample means of a simple
    random sample without replacement, unbiased for the full-region means, with standard error
    sigma / sqrt(m) * sqrt((n - m) / (n - 1)) for a region of n pixels and m samples.
    """
    flat = regions_maps.reshape(-1)
    if per_region is None:
        keep = np.arange(flat.shape[0])
    else:
        # Sort pixels by (region, random key) and keep the first `per_region` of each region. One
        # float key, region + u with u in [0, 1), orders as the pair does and sorts ~3.5x faster
        # than lexsort on the pair (13.8M pixels at the paper's scale: 1.8 s against 6.7 s).
        order = np.argsort(flat + rng.random(flat.shape[0]))
        sorted_regions = flat[order]
        starts = np.searchsorted(sorted_regions, np.arange(num_regions))
        rank = np.arange(flat.shape[0]) - starts[sorted_regions]
        keep = np.sort(order[rank < per_region])
    n, h, w = regions_maps.shape
    f, rem = np.divmod(keep, h * w)
    r, c = np.divmod(rem, w)
    return f, r, c, flat[keep]
