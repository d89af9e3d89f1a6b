"""maxmin_balanced: the greedy of Eq. 3 on terms divided by their spreads, against a brute force."""

import numpy as np
import pytest
from test_strategies import make_pool, naive_best_pair, naive_greedy, naive_terms

from semal_plugin.strategies.entropy import EntropyStrategy
from semal_plugin.strategies.maxmin import BalancedMaxMin, MaxMinStrategy


def spread(v):
    return np.percentile(v, 90) - np.percentile(v, 10)


def naive_balanced_terms(pool):
    """The balanced terms computed independently: nearest-labelled distances by brute force."""
    return naive_balance(pool, *naive_terms(pool, True, True, True))


def naive_balance(pool, u, blocks):
    """u and the blocks divided by their spreads over the candidates, by brute force."""
    ids, centres = pool.unlabelled_ids(), np.flatnonzero(pool.labelled)
    u = u / spread(u[ids])
    out = []
    for b in blocks:
        if len(centres):
            d = np.array([min(np.linalg.norm(b[x] - b[c]) for c in centres) for x in ids])
        else:
            d = np.linalg.norm(b[ids] - b[ids].mean(0), axis=1)
        out.append(b / spread(d))
    return u, out


@pytest.mark.parametrize("seed", range(3))
def test_balanced_matches_the_bruteforce_greedy_on_balanced_terms(seed):
    rng = np.random.default_rng(300 + seed)
    pool = make_pool(int(rng.integers(30, 60)), rng)
    picks = BalancedMaxMin().select(pool, 8, np.random.default_rng(0))
    u, blocks = naive_balanced_terms(pool)
    assert picks.tolist() == naive_greedy(u, blocks, np.flatnonzero(pool.labelled), pool.unlabelled_ids(), 8)


def test_balanced_with_nothing_labelled_starts_from_the_best_balanced_pair():
    rng = np.random.default_rng(7)
    pool = make_pool(40, rng, labelled_fraction=0.0)
    picks = BalancedMaxMin().select(pool, 6, np.random.default_rng(0))
    u, blocks = naive_balanced_terms(pool)
    pair = naive_best_pair(u, blocks, pool.unlabelled_ids())
    rest = naive_greedy(u, blocks, pair, [i for i in pool.unlabelled_ids() if i not in pair], 4)
    assert picks.tolist() == pair + rest


def test_when_distances_are_small_the_paper_reading_follows_entropy_and_balanced_does_not():
    rng = np.random.default_rng(11)
    pool = make_pool(600, rng, labelled_fraction=0.05)
    # As measured on the built-in room (docs/results.md#maxmin-normalisation): each region lies close
    # to a labelled one compared with the pool's extent (here: a few far regions set the scale).
    for name, dim in (("features", 6), ("centroids", 3)):
        x = rng.random((600, dim))
        x[:3] *= 50.0
        setattr(pool, name, x.astype(np.float32))
    k = 40
    entropy = set(EntropyStrategy().select(pool, k, np.random.default_rng(0)).tolist())
    paper = set(MaxMinStrategy().select(pool, k, np.random.default_rng(0)).tolist())
    balanced = set(BalancedMaxMin().select(pool, k, np.random.default_rng(0)).tolist())
    assert len(paper & entropy) / k >= 0.9
    assert len(balanced & entropy) / k <= 0.6
