"""Selection benchmark: time Strategy.select on a synthetic pool of the paper's shape.

The pool: frames of 300 regions (SEEDS, paper Sec. IV-B), 5% labelled at random (round 0), mean
entropy uniform in [0, log C], features = class logits (a one-hot class bump of 6 plus unit
Gaussian noise, C = feature_dim classes) and class_probs their softmax, centroids uniform in a 6 x 5 x 3 m room. For ViewAL a
plausible sparse overlap: every region overlaps 8 regions of frames up to two away, by 0-60%.
"""

from __future__ import annotations

import os
import time

import numpy as np
import scipy.sparse as sp

from ..loop.stats import PoolStats, ViewStats
from ..strategies.base import get_strategy
from .machine import cpu_model

REGIONS_PER_FRAME = 300


def synthetic_pool(regions: int, feature_dim: int = 25, seed: int = 0, views: bool = False) -> PoolStats:
    rng = np.random.default_rng(seed)
    frames = np.arange(regions) // REGIONS_PER_FRAME
    labelled = np.zeros(regions, dtype=bool)
    labelled[rng.choice(regions, size=max(1, round(0.05 * regions)), replace=False)] = True
    features = rng.standard_normal((regions, feature_dim)).astype(np.float32)
    features[np.arange(regions), rng.integers(0, feature_dim, regions)] += 6.0
    pool = PoolStats(
        frames=frames,
        sizes=rng.integers(40, 120, regions),
        labelled=labelled,
        entropy=rng.random(regions) * np.log(feature_dim),
        features=features,
        centroids=(rng.random((regions, 3)) * [6.0, 5.0, 3.0]).astype(np.float32),
    )
    e = np.exp(features - features.max(1, keepdims=True))
    pool.class_probs = (e / e.sum(1, keepdims=True)).astype(np.float32)  # the softmax of those logits
    if views:
        n_frames = int(frames[-1]) + 1
        a = np.repeat(np.arange(regions), 8)
        tf = np.clip(frames[a] + rng.choice([-2, -1, 1, 2], a.shape), 0, n_frames - 1)
        b = np.minimum(tf * REGIONS_PER_FRAME + rng.integers(0, REGIONS_PER_FRAME, a.shape), regions - 1)
        keep = frames[b] != frames[a]
        ov = sp.coo_matrix((rng.random(int(keep.sum())) * 0.6, (a[keep], b[keep])), shape=(regions, regions))
        pool.views = ViewStats(rng.random(regions), rng.random(regions), ov.tocsr())
    return pool


def bench_select(strategy: str, regions: int, k: int, feature_dim: int = 25, seed: int = 0, repeats: int = 3) -> dict:
    """Best-of-`repeats` wall time of get_strategy(strategy).select on the synthetic pool, with
    what the time depends on (the CPU, numpy; the greedy kernels compute in float32)."""
    s = get_strategy(strategy)
    pool = synthetic_pool(regions, feature_dim, seed, views="views" in s.needs)
    best = np.inf
    for _ in range(max(1, repeats)):
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        picks = s.select(pool, k, rng)
        best = min(best, time.perf_counter() - t0)
    if len(picks) != min(k, int((~pool.labelled).sum())):
        raise RuntimeError(f"strategy '{strategy}' returned {len(picks)} picks for k={k}")
    return {
        "strategy": strategy, "regions": regions, "k": k, "seconds": best, "feature_dim": feature_dim,
        "cpu": cpu_model(), "cpus": os.cpu_count(), "precision": "fp32", "numpy": np.__version__,
    }


def bench_select_scaling(
    strategy: str, k_fraction: float = 0.05, sizes: tuple[int, ...] = (13500, 27000, 54000), **kwargs
) -> list[dict]:
    """bench_select at several pool sizes with K = k_fraction of the pool. The greedy strategies are
    O(K n f) in the worst case, so with K growing with n, seconds / (K n) is the number that should
    stay flat (the lazy kernel of strategies.greedy usually does better than that bound)."""
    return [bench_select(strategy, n, max(1, round(k_fraction * n)), **kwargs) for n in sizes]
