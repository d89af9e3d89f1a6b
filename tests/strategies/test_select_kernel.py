"""The lazy greedy kernel (strategies.greedy) on a pool of the bench's shape: large enough that its
catch-ups stop early (below the threshold, and for max-min by the unary bound), yet every pick is
the argmax of the plain float64 running minimum up to float32 rounding."""

from __future__ import annotations

import numpy as np
import pytest

from semal_plugin.strategies.coreset import CoreSetStrategy
from semal_plugin.strategies.greedy import GreedySpace, farthest_first
from semal_plugin.strategies.maxmin import MaxMinStrategy, maxmin_terms
from semal_plugin.tools.bench_select import synthetic_pool
from test_strategies import assert_greedy_path


@pytest.mark.parametrize("strategy", ["maxmin", "coreset"])
def test_lazy_kernel_follows_the_plain_greedy_on_a_bench_shaped_pool(strategy):
    pool = synthetic_pool(9000)  # 5% labelled, 25-class logit features, room centroids
    k = 450
    if strategy == "maxmin":
        picks = MaxMinStrategy().select(pool, k, np.random.default_rng(0))
        u, blocks = maxmin_terms(pool, True, True, True, "maxmin")
    else:
        picks = CoreSetStrategy().select(pool, k, np.random.default_rng(0))
        u, blocks = None, [pool.features]
    assert len(np.unique(picks)) == k and not pool.labelled[picks].any()
    blocks = [np.asarray(b, dtype=np.float64) for b in blocks]
    exact = assert_greedy_path(u, blocks, np.flatnonzero(pool.labelled), pool.unlabelled_ids(), picks)
    assert exact >= k - 3  # only float32 near-ties may differ from the float64 argmax


def test_unary_bound_stop_gives_the_picks_of_applying_every_centre():
    # The catch-up's early stop for max-min (h(x) + h(y) >= bound) must not change a bound: the
    # kernel's picks equal a float32 loop that applies every centre to every candidate.
    rng = np.random.default_rng(4)
    n, k = 6000, 40
    space = GreedySpace([rng.standard_normal((n, 8)), rng.random((n, 3))], 0.5 * rng.random(n))
    centres = rng.choice(n, 600, replace=False)
    candidates = np.setdiff1d(np.arange(n), centres)
    picks = farthest_first(space, centres, candidates, k)
    D = space.min_to(candidates, centres)
    ref = []
    for _ in range(k):
        i = int(np.argmax(D))
        ref.append(int(candidates[i]))
        D = np.minimum(D, space.min_to(candidates, candidates[i : i + 1]))
        D[i] = -np.inf
    assert picks.tolist() == ref
