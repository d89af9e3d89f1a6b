"""maxmin_rarity: the greedy of Eq. 3 on class rarity and feature distance, balanced; its picks
against a brute force, and that it reads neither entropy nor centroids."""

import numpy as np
import pytest
from test_maxmin_balanced import naive_balance
from test_maxmin_classbal import naive_rarity_weights
from test_strategies import make_pool, naive_best_pair, naive_greedy, naive_terms

from semal_plugin.strategies.maxmin import RarityMaxMin


def naive_rarity_terms(pool):
    """The terms computed independently: loops for the class shares, brute-force spreads."""
    _, blocks = naive_terms(pool, False, True, False)
    w = naive_rarity_weights(pool)
    return naive_balance(pool, w / w.max(), blocks)


@pytest.mark.parametrize("seed", range(3))
def test_rarity_matches_the_bruteforce_greedy_on_its_terms(seed):
    rng = np.random.default_rng(500 + seed)
    pool = make_pool(int(rng.integers(30, 60)), rng)
    picks = RarityMaxMin().select(pool, 8, np.random.default_rng(0))
    u, blocks = naive_rarity_terms(pool)
    assert picks.tolist() == naive_greedy(u, blocks, np.flatnonzero(pool.labelled), pool.unlabelled_ids(), 8)


def test_with_nothing_labelled_every_class_weighs_alike_and_it_starts_from_the_farthest_pair():
    rng = np.random.default_rng(9)
    pool = make_pool(40, rng, labelled_fraction=0.0)
    picks = RarityMaxMin().select(pool, 6, np.random.default_rng(0))
    _, blocks = naive_terms(pool, False, True, False)
    ids = pool.unlabelled_ids()
    d = np.linalg.norm(blocks[0][ids] - blocks[0][ids].mean(0), axis=1)
    blocks = [blocks[0] / (np.percentile(d, 90) - np.percentile(d, 10))]
    u = np.ones(len(pool.sizes))  # no labelled class: every weight is sqrt(C), divided by its maximum
    pair = naive_best_pair(u, blocks, ids)
    rest = naive_greedy(u, blocks, pair, [i for i in ids if i not in pair], 4)
    assert picks.tolist() == pair + rest


def test_reads_neither_entropy_nor_centroids():
    rng = np.random.default_rng(11)
    pool = make_pool(80, rng)
    picks = RarityMaxMin().select(pool, 10, np.random.default_rng(0))
    pool.entropy = rng.random(80)[::-1].copy()
    pool.centroids = rng.random((80, 3)).astype(np.float32)
    assert RarityMaxMin().select(pool, 10, np.random.default_rng(0)).tolist() == picks.tolist()


def test_with_distances_alike_the_regions_of_an_unlabelled_class_go_first():
    rng = np.random.default_rng(5)
    n = 200
    pool = make_pool(n, rng, labelled_fraction=0.2)
    pool.features[:] = 1.0  # every distance alike: only the rarity term decides
    rare = np.zeros(n, bool)
    rare[rng.choice(np.flatnonzero(~pool.labelled), 20, replace=False)] = True
    probs = np.full((n, 4), 0.02)
    probs[~rare, 0] = 0.94  # everything labelled, and most candidates, read as class 0
    probs[rare, 3] = 0.94  # 20 candidates read as class 3, of which nothing is labelled
    pool.class_probs = probs.astype(np.float32)
    assert sorted(RarityMaxMin().select(pool, 20, np.random.default_rng(0))) == np.flatnonzero(rare).tolist()
