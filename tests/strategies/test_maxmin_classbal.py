"""maxmin_classbal: maxmin_balanced with its entropy term weighted toward the classes the labelled
set lacks; its weights by hand, its picks against a brute force, and what the weights change."""

import numpy as np
import pytest
from test_maxmin_balanced import naive_balance
from test_strategies import make_pool, naive_greedy, naive_terms

from semal_plugin.strategies.maxmin import BalancedMaxMin, ClassBalancedMaxMin, rare_class_weights


def test_weights_by_hand():
    pool = make_pool(4, np.random.default_rng(0))
    pool.labelled = np.array([True, True, False, False])
    pool.sizes = np.array([30, 10, 5, 5])
    pool.class_probs = np.array([[0.9, 0.1, 0.0], [0.2, 0.7, 0.1], [0.3, 0.3, 0.4], [0.6, 0.4, 0.0]], dtype=np.float32)
    # dominant classes 0, 1, 2, 0; labelled shares s = (30/40, 10/40, 0), C = 3
    expect = [1 / np.sqrt(0.75 + 1 / 3), 1 / np.sqrt(0.25 + 1 / 3), 1 / np.sqrt(1 / 3), 1 / np.sqrt(0.75 + 1 / 3)]
    assert rare_class_weights(pool, "x") == pytest.approx(expect)
    pool.labelled[:] = False  # nothing labelled: every class alike, so every region alike
    assert rare_class_weights(pool, "x") == pytest.approx([np.sqrt(3)] * 4)


def naive_rarity_weights(pool):
    """w(x) = 1 / sqrt(s_c(x) + 1/C) by loops over the labelled regions and every region."""
    p = pool.class_probs
    n_cls = p.shape[1]
    mass = np.zeros(n_cls)
    for r in np.flatnonzero(pool.labelled):
        mass[int(np.argmax(p[r]))] += pool.sizes[r]
    share = mass / mass.sum()
    return np.array([1 / np.sqrt(share[int(np.argmax(p[r]))] + 1 / n_cls) for r in range(len(p))])


def naive_classbal_terms(pool):
    """The terms computed independently: loops for the class shares and the nearest-labelled distances."""
    u, blocks = naive_terms(pool, True, True, True)
    return naive_balance(pool, u * naive_rarity_weights(pool), blocks)


@pytest.mark.parametrize("seed", range(3))
def test_classbal_matches_the_bruteforce_greedy_on_its_terms(seed):
    rng = np.random.default_rng(400 + seed)
    pool = make_pool(int(rng.integers(30, 60)), rng)
    picks = ClassBalancedMaxMin().select(pool, 8, np.random.default_rng(0))
    u, blocks = naive_classbal_terms(pool)
    assert picks.tolist() == naive_greedy(u, blocks, np.flatnonzero(pool.labelled), pool.unlabelled_ids(), 8)


def test_with_distances_alike_the_regions_of_an_unlabelled_class_go_first():
    rng = np.random.default_rng(5)
    n = 200
    pool = make_pool(n, rng, labelled_fraction=0.2)
    pool.features[:] = 1.0  # every distance alike: only the unary term decides
    pool.centroids[:] = 2.0
    rare = np.zeros(n, bool)
    rare[rng.choice(np.flatnonzero(~pool.labelled), 40, replace=False)] = True
    probs = np.full((n, 4), 0.02)
    probs[~rare, 0] = 0.94  # everything labelled, and most candidates, read as class 0
    probs[rare, 3] = 0.94  # 40 candidates read as class 3, of which nothing is labelled
    pool.class_probs = probs.astype(np.float32)
    k = 20
    by_entropy = lambda ids: ids[np.argsort(-pool.entropy[ids], kind="stable")][:k].tolist()  # noqa: E731
    rare_ids, candidates = np.flatnonzero(rare), pool.unlabelled_ids()
    assert sorted(ClassBalancedMaxMin().select(pool, k, np.random.default_rng(0))) == sorted(by_entropy(rare_ids))
    assert sorted(BalancedMaxMin().select(pool, k, np.random.default_rng(0))) == sorted(by_entropy(candidates))
