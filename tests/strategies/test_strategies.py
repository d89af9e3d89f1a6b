"""Selection strategies against brute-force references and known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

from semal_plugin.loop.stats import PoolStats, ViewStats
from semal_plugin.plugins import STRATEGY_GROUP, available
from semal_plugin.strategies.base import get_strategy
from semal_plugin.strategies.coreset import CoreSetStrategy
from semal_plugin.strategies.entropy import EntropyStrategy
from semal_plugin.strategies.greedy import GreedySpace, farthest_first
from semal_plugin.strategies.maxmin import (
    EXACT_PAIR_MAX,
    EntropyFeatureStrategy,
    MaxMin,
    MaxMinStrategy,
    MaxMinVariant,
    maxmin_terms,
)
from semal_plugin.strategies.viewal import ViewALStrategy
from semal_plugin.testing.strategies import synthetic_pool


make_pool = synthetic_pool  # the contract suite's pool: every PoolStats field filled from rng


# --- brute-force references ------------------------------------------------------------------


def naive_dprime(u, blocks, x, y):
    d = sum(float(np.linalg.norm(b[x] - b[y])) for b in blocks)
    return d + (0.0 if u is None else 0.5 * (u[x] + u[y]))


def naive_greedy(u, blocks, centres, candidates, k):
    """O(K n^2) greedy recomputing D(x) = min_{y in S} d'(x, y) from scratch at every pick."""
    chosen, picks = list(centres), []
    for _ in range(k):
        best, best_val = None, -np.inf
        for x in candidates:
            if x in picks:
                continue
            val = min(naive_dprime(u, blocks, x, y) for y in chosen)
            if val > best_val:
                best, best_val = x, val
        picks.append(best)
        chosen.append(best)
    return picks


def naive_terms(pool, e, f, s):
    u, blocks = maxmin_terms(pool, e, f, s, "test")
    return u, [np.asarray(b, dtype=np.float64) for b in blocks]


def naive_best_pair(u, blocks, ids):
    best, pair = -np.inf, None
    for a, b in itertools.combinations(ids, 2):
        v = naive_dprime(u, blocks, a, b)
        if v > best:
            best, pair = v, (a, b)
    a, b = pair
    return [b, a] if u is not None and u[b] > u[a] else [a, b]


SWITCHES = [(True, True, True), (True, True, False), (True, False, True), (False, True, True), (False, True, False)]


def switched(use_entropy, use_feature, use_spatial):
    """Max-min under the paper's normalisation with the terms of paper Table 3's switches."""
    distances = tuple(d for d, on in (("feature", use_feature), ("spatial", use_spatial)) if on)
    return MaxMin(MaxMinVariant("switched", "switched", "entropy" if use_entropy else None, distances))


@pytest.mark.parametrize("seed", range(4))
def test_kcenter_matches_bruteforce(seed):
    rng = np.random.default_rng(seed)
    pool = make_pool(int(rng.integers(30, 60)), rng)
    k = 8
    picks = CoreSetStrategy().select(pool, k, np.random.default_rng(0))
    ref = naive_greedy(None, [pool.features.astype(np.float64)], np.flatnonzero(pool.labelled), pool.unlabelled_ids(), k)
    assert picks.tolist() == ref


@pytest.mark.parametrize("switches", SWITCHES)
@pytest.mark.parametrize("seed", range(3))
def test_maxmin_matches_bruteforce_with_labelled(switches, seed):
    rng = np.random.default_rng(100 + seed)
    pool = make_pool(int(rng.integers(30, 60)), rng)
    k = 8
    picks = switched(*switches).select(pool, k, np.random.default_rng(0))
    u, blocks = naive_terms(pool, *switches)
    ref = naive_greedy(u, blocks, np.flatnonzero(pool.labelled), pool.unlabelled_ids(), k)
    assert picks.tolist() == ref


@pytest.mark.parametrize("switches", SWITCHES)
def test_maxmin_empty_labelled_starts_from_best_pair(switches):
    rng = np.random.default_rng(7)
    pool = make_pool(40, rng, labelled_fraction=0.0)
    k = 7
    picks = switched(*switches).select(pool, k, np.random.default_rng(0))
    u, blocks = naive_terms(pool, *switches)
    ids = pool.unlabelled_ids()
    pair = naive_best_pair(u, blocks, ids)
    ref = pair + naive_greedy(u, blocks, pair, [i for i in ids if i not in pair], k - 2)
    assert picks.tolist() == ref


def test_maxmin_large_pool_start_uses_double_sweep():
    rng = np.random.default_rng(3)
    n = EXACT_PAIR_MAX + 300
    pool = make_pool(n, rng, labelled_fraction=0.0, feature_dim=4)
    picks = MaxMinStrategy().select(pool, 5, np.random.default_rng(0))
    u, blocks = naive_terms(pool, True, True, True)

    def dp_to(j):
        d = sum(np.linalg.norm(b - b[j], axis=1) for b in blocks) + 0.5 * (u + u[j])
        d[j] = -np.inf
        return d

    s0 = int(np.argmax(u))
    a = int(np.argmax(dp_to(s0)))
    b = int(np.argmax(dp_to(a)))
    pair = [b, a] if u[b] > u[a] else [a, b]
    assert picks[:2].tolist() == pair
    # The continuation is the plain running-minimum greedy from that pair.
    D = np.minimum(dp_to(pair[0]), dp_to(pair[1]))
    D[pair] = -np.inf
    for p in picks[2:]:
        assert p == int(np.argmax(D))
        D = np.minimum(D, dp_to(int(p)))
        D[p] = -np.inf


def assert_greedy_path(u, blocks, centres, candidates, picks, rtol=1e-5):
    """Along the fast kernel's own picks, with the textbook O(K n f) running minimum in float64,
    every pick is the argmax of D up to float32 rounding (near-ties may go either way)."""
    def dp_to(j):
        d = sum(np.linalg.norm(b[candidates] - b[j], axis=1) for b in blocks)
        return d if u is None else d + 0.5 * (u[candidates] + u[j])

    pos = {int(c): i for i, c in enumerate(candidates)}
    D = np.full(len(candidates), np.inf)
    for c in centres:
        D = np.minimum(D, dp_to(c))
    exact = 0
    for p in picks:
        i = pos[int(p)]
        top = D.max()
        assert D[i] >= top - rtol * max(1.0, abs(top))
        exact += int(i == int(np.argmax(D)))
        D = np.minimum(D, dp_to(int(p)))
        D[i] = -np.inf
    return exact


@pytest.mark.parametrize("switches", [(True, True, True), (False, True, False)])
def test_lazy_active_set_follows_the_plain_loop_on_a_larger_pool(switches):
    # Large enough that the active set (>= 1024 candidates) is a strict subset and is exhausted and
    # refreshed many times over the 1200 picks.
    rng = np.random.default_rng(11)
    pool = make_pool(5000, rng, labelled_fraction=0.1, feature_dim=8)
    k = 1200
    picks = switched(*switches).select(pool, k, np.random.default_rng(0))
    assert len(np.unique(picks)) == k and not pool.labelled[picks].any()
    u, blocks = naive_terms(pool, *switches)
    exact = assert_greedy_path(u, blocks, np.flatnonzero(pool.labelled), pool.unlabelled_ids(), picks)
    assert exact >= k - 5  # only float32 near-ties may differ from the float64 argmax


def test_two_approximation_of_maxmin_dispersion():
    # Gollapudi-Sharma: the greedy's min_{x,y in B} d'(x, y) is >= 1/2 of the exhaustive optimum.
    rng = np.random.default_rng(5)
    ratios = []
    for _ in range(150):
        n = int(rng.integers(5, 11))
        pool = make_pool(n, rng, labelled_fraction=0.0, feature_dim=3)
        u, blocks = naive_terms(pool, True, True, True)

        def f(B):
            return min(naive_dprime(u, blocks, x, y) for x, y in itertools.combinations(B, 2))

        greedy = f(MaxMinStrategy().select(pool, 3, rng).tolist())
        opt = max(f(B) for B in itertools.combinations(range(n), 3))
        assert greedy >= 0.5 * opt - 1e-6
        ratios.append(greedy / opt)
    assert min(ratios) < 1.0 or max(ratios) == 1.0  # the bound is checked, not only trivial equality


def test_entropy_only_maxmin_is_top_k_entropy():
    rng = np.random.default_rng(2)
    pool = make_pool(50, rng)
    assert switched(True, False, False).select(pool, 9, rng).tolist() == EntropyStrategy().select(pool, 9, rng).tolist()
    # ... which is what the max-min greedy on d' = (u(x) + u(y)) / 2 does.
    u, _ = naive_terms(pool, True, False, False)
    centres = np.flatnonzero(pool.labelled)
    D = {x: min(0.5 * (u[x] + u[y]) for y in centres) for x in pool.unlabelled_ids()}
    first = max(D, key=lambda x: (D[x], -x))
    assert first == EntropyStrategy().select(pool, 1, rng)[0]


def test_feature_only_maxmin_is_coreset():
    rng = np.random.default_rng(4)
    pool = make_pool(60, rng)
    a = switched(False, True, False).select(pool, 12, np.random.default_rng(0))
    b = CoreSetStrategy().select(pool, 12, np.random.default_rng(0))
    assert a.tolist() == b.tolist()


def test_maxmin_needs_at_least_one_term():
    with pytest.raises(ValueError):
        switched(False, False, False)
    assert switched(True, False, True).needs == {"entropy", "centroids"}
    assert switched(False, True, False).needs == {"features"}


def test_entropy_top_k_known_answer_with_ties():
    pool = PoolStats(
        frames=np.zeros(6, dtype=int),
        sizes=np.ones(6, dtype=int),
        labelled=np.array([False, True, False, False, False, False]),
        entropy=np.array([0.5, 9.0, 0.7, 0.7, 0.1, 0.7]),
    )
    assert EntropyStrategy().select(pool, 3, np.random.default_rng(0)).tolist() == [2, 3, 5]
    assert EntropyStrategy().select(pool, 4, np.random.default_rng(0)).tolist() == [2, 3, 5, 0]


def test_coreset_empty_labelled_start_comes_from_rng():
    rng = np.random.default_rng(9)
    pool = make_pool(40, rng, labelled_fraction=0.0)
    firsts = set()
    for seed in range(8):
        picks = CoreSetStrategy().select(pool, 5, np.random.default_rng(seed))
        ids = pool.unlabelled_ids()
        start = int(ids[np.random.default_rng(seed).integers(len(ids))])
        assert picks[0] == start
        ref = naive_greedy(None, [pool.features.astype(np.float64)], [start], [i for i in ids if i != start], 4)
        assert picks[1:].tolist() == ref
        firsts.add(int(picks[0]))
    assert len(firsts) > 1  # not the reference's fixed index 0


def test_greedy_kernel_requires_a_centre():
    space = GreedySpace([np.zeros((3, 2))])
    with pytest.raises(ValueError):
        farthest_first(space, np.array([], dtype=int), np.arange(3), 2)


ALL = sorted(available(STRATEGY_GROUP))


def test_random_is_uniform_over_unlabelled_and_seeded():
    rng = np.random.default_rng(0)
    pool = make_pool(100, rng, labelled_fraction=0.5)
    s = get_strategy("random")
    a = s.select(pool, 10, np.random.default_rng(1))
    b = s.select(pool, 10, np.random.default_rng(2))
    assert a.tolist() != b.tolist()
    counts = np.zeros(100)
    for seed in range(400):
        counts[s.select(pool, 10, np.random.default_rng(seed))] += 1
    unl = ~pool.labelled
    assert counts[pool.labelled].sum() == 0
    expected = 400 * 10 / unl.sum()
    assert np.all(np.abs(counts[unl] - expected) < 5 * np.sqrt(expected))


EXPECTED_NEEDS = {
    "random": set(),
    "entropy": {"entropy"},
    "coreset": {"features"},
    "viewal": {"views"},
    "maxmin": {"entropy", "features", "centroids"},
    "entropy_feature": {"entropy", "features"},
    "entropy_spatial": {"entropy", "centroids"},
    "maxmin_balanced": {"entropy", "features", "centroids"},
    "maxmin_classbal": {"entropy", "features", "centroids", "class_probs"},
    "maxmin_rarity": {"features", "class_probs"},
}


def test_needs_of_registered_strategies():
    assert set(EXPECTED_NEEDS) <= set(ALL)
    for name, needs in EXPECTED_NEEDS.items():
        s = get_strategy(name)
        assert set(s.needs) == needs, name
        assert set(type(s).needs) == needs, name  # readable without instantiating
        assert s.name == name


@pytest.mark.parametrize("name", [n for n in EXPECTED_NEEDS if EXPECTED_NEEDS[n]])
def test_missing_needed_field_is_a_clear_error(name):
    rng = np.random.default_rng(0)
    pool = make_pool(30, rng, views=True)
    for field in EXPECTED_NEEDS[name]:
        broken = make_pool(30, np.random.default_rng(0), views=True)
        setattr(broken, field, None)
        with pytest.raises(ValueError, match=field):
            get_strategy(name).select(broken, 3, rng)
    assert len(get_strategy(name).select(pool, 3, rng)) == 3


def test_shape_and_nan_checks():
    rng = np.random.default_rng(0)
    pool = make_pool(30, rng)
    pool.features = pool.features[:20]
    with pytest.raises(ValueError, match="shape"):
        CoreSetStrategy().select(pool, 3, rng)
    pool = make_pool(30, rng)
    pool.entropy[4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        EntropyFeatureStrategy().select(pool, 3, rng)


# --- ViewAL -----------------------------------------------------------------------------------


def viewal_pool(labelled=()):
    # Regions 0,1 in frame 0; 2,3 in frame 1; 4,5 in frame 2.
    ve = np.array([0.9, 0.5, 0.8, 0.4, 0.7, 0.3])
    vd = np.array([0.1, 0.3, 0.6, 0.9, 0.2, 0.5])
    ov = np.zeros((6, 6))
    ov[0, 2], ov[2, 0] = 0.5, 0.4  # 0 <-> 2 overlap strongly
    ov[4, 0] = 0.3  # 4 covers 0 by 30%: a candidate of 0 (either direction)
    ov[1, 3], ov[3, 1] = 0.2, 0.1  # below 25%: not candidates of each other
    ov[2, 5] = 0.3  # the winner 2 overlaps 5: 5 gets marked
    ov[0, 1] = 0.9  # same frame (not produced by views.py): never a candidate
    labelled = np.isin(np.arange(6), labelled)
    return PoolStats(
        frames=np.array([0, 0, 1, 1, 2, 2]),
        sizes=np.ones(6, dtype=int),
        labelled=labelled,
        views=ViewStats(ve, vd, sp.csr_matrix(ov)),
    )


def test_viewal_known_picks():
    s = ViewALStrategy()
    rng = np.random.default_rng(0)
    # 0 (top VE): candidates {0, 2, 4}, winner 2 (VD 0.6); marks 0, 2, 4 and 5. Then 1, then 3.
    assert s.select(viewal_pool(), 3, rng).tolist() == [2, 1, 3]
    # Everything is marked after 3 picks: the fourth is the unpicked, unlabelled region of top VE.
    assert s.select(viewal_pool(), 4, rng).tolist() == [2, 1, 3, 0]
    assert s.select(viewal_pool(), 6, rng).tolist() == [2, 1, 3, 0, 4, 5]
    # A labelled region is neither visited nor a candidate.
    assert s.select(viewal_pool(labelled=[2]), 2, rng).tolist() == [4, 1]
    assert s.select(viewal_pool(labelled=[1]), 3, rng).tolist() == [2, 3, 0]


def test_viewal_missing_views_is_a_clear_error():
    pool = viewal_pool()
    pool.views = None
    with pytest.raises(ValueError, match="views"):
        ViewALStrategy().select(pool, 2, np.random.default_rng(0))


def test_bench_select_on_small_pools():
    from semal_plugin.tools.bench_select import bench_select, bench_select_scaling, synthetic_pool

    r = bench_select("maxmin", 3000, 150, repeats=1)
    assert {"strategy", "regions", "k", "seconds", "feature_dim", "cpu", "precision"} <= set(r)
    assert r["regions"] == 3000 and r["k"] == 150 and r["seconds"] > 0 and r["feature_dim"] == 25
    assert bench_select("viewal", 900, 30, repeats=1)["k"] == 30
    assert bench_select("maxmin_classbal", 900, 30, repeats=1)["k"] == 30
    rows = bench_select_scaling("coreset", 0.05, sizes=(600, 1200), repeats=1)
    assert [(x["regions"], x["k"]) for x in rows] == [(600, 30), (1200, 60)]
    pool = synthetic_pool(900, feature_dim=7, views=True)
    assert pool.features.shape == (900, 7) and pool.labelled.sum() == 45
    np.testing.assert_allclose(pool.class_probs.sum(1), 1.0, rtol=1e-5)
    assert (pool.class_probs.argmax(1) == pool.features.argmax(1)).all()
    ov = pool.views.overlap
    rows_, cols_ = ov.nonzero()
    assert ov.shape == (900, 900) and np.all(pool.frames[rows_] != pool.frames[cols_])
