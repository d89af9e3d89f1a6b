"""probcover: delta by the purity rule, the ball graph and the greedy coverage against a brute force
in float64 loops, and a hand-made pool whose picks are known."""

from __future__ import annotations

import numpy as np
import pytest
from test_strategies import make_pool

from semal_plugin.loop.stats import PoolStats
from semal_plugin.strategies.probcover import ALPHA, MARGIN, ProbCoverStrategy, purity_delta, unit_features


def naive_delta(x, pseudo, alpha=ALPHA):
    """The largest delta, among the pairwise distances, whose purity (share of points whose open
    delta-ball holds only their own pseudo-label) is at least alpha: tried one by one."""
    n = len(x)
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    best = -np.inf
    for delta in np.unique(d):
        pure = sum(all(pseudo[j] == pseudo[i] for j in range(n) if d[i, j] < delta) for i in range(n))
        if pure >= alpha * n - 1e-9:
            best = max(best, delta)
    return best, d


def naive_probcover(pool, k, rng):
    """Yehuda et al.'s greedy as their reference code runs it: the edge list of the delta-balls,
    edges into covered points removed, the largest out-degree taken (lowest id on ties)."""
    x = unit_features(pool.features)
    delta, d = naive_delta(x, pool.class_probs.argmax(1))
    n = len(x)
    edges = [(i, j) for i in range(n) for j in range(n) if d[i, j] < delta * (1 - MARGIN)]
    covered = {j for i, j in edges if pool.labelled[i]}
    edges = [(i, j) for i, j in edges if j not in covered]
    picks = []
    while len(picks) < k:
        deg = np.zeros(n, int)
        for i, _ in edges:
            deg[i] += 1
        deg[pool.labelled] = -1
        deg[picks] = -1
        cur = int(np.argmax(deg))
        if deg[cur] <= 0:
            taken = pool.labelled.copy()
            taken[picks] = True
            rest = np.flatnonzero(~taken)
            return picks + rng.choice(rest, size=k - len(picks), replace=False).tolist()
        new = {j for i, j in edges if i == cur}
        edges = [(i, j) for i, j in edges if j not in new]
        picks.append(cur)
    return picks


@pytest.mark.parametrize("seed", range(4))
def test_delta_is_the_largest_with_purity_at_least_alpha(seed):
    rng = np.random.default_rng(seed)
    x = unit_features(rng.standard_normal((40, 3)))
    pseudo = rng.integers(0, 3, 40)
    pseudo[:8] = 0  # some balls pure, some not
    want, _ = naive_delta(x, pseudo)
    assert purity_delta(x, pseudo, np.arange(40)) == pytest.approx(want, rel=1e-5)


@pytest.mark.parametrize("seed", range(4))
def test_picks_equal_the_bruteforce_greedy(seed):
    rng = np.random.default_rng(200 + seed)
    n = int(rng.integers(30, 60))
    pool = make_pool(n, rng, feature_dim=5)
    # features that cluster by the predicted class, so that balls hold up to 4-12 regions and the
    # picks are not the id order
    cls = pool.class_probs.argmax(1)
    pool.features = (np.eye(5)[cls] * 2 + 0.5 * rng.standard_normal((n, 5))).astype(np.float32)
    k = 12
    picks = ProbCoverStrategy().select(pool, k, np.random.default_rng(0))
    assert picks.tolist() == naive_probcover(pool, k, np.random.default_rng(0))


def arc_pool(labelled=()):
    """Seven regions on the unit circle: A at 0, 2, 4, 6 degrees (class 0), B at 90, 92 (class 1),
    C at 180 (class 1). delta = the smallest distance between classes, chord(84 degrees) from 6 to
    90: a ball is then an arc of under 84 degrees, so A, B and C are each one ball."""
    deg = np.array([0, 2, 4, 6, 90, 92, 180], dtype=np.float64)
    f = np.stack([np.cos(np.radians(deg)), np.sin(np.radians(deg))], 1) * 3.0  # any norm: normalised
    cls = np.array([0, 0, 0, 0, 1, 1, 1])
    probs = np.where(np.eye(2)[cls] > 0, 0.8, 0.2)
    lab = np.zeros(7, bool)
    lab[list(labelled)] = True
    return PoolStats(frames=np.zeros(7, int), sizes=np.full(7, 10), labelled=lab, features=f.astype(np.float32),
                     class_probs=probs.astype(np.float32))


def test_known_answer_on_an_arc():
    pool = arc_pool()
    x = unit_features(pool.features)
    assert purity_delta(x, pool.class_probs.argmax(1), np.arange(7)) == pytest.approx(2 * np.sin(np.radians(42)), rel=1e-6)
    # Cover A (4 regions, the lowest id first), then B (2), then C (1).
    assert ProbCoverStrategy().select(pool, 3, np.random.default_rng(0)).tolist() == [0, 4, 6]


def test_known_answer_labelled_coverage_and_full_coverage():
    pool = arc_pool(labelled=[5])  # B is covered by its labelled region
    picks = ProbCoverStrategy().select(pool, 4, np.random.default_rng(0)).tolist()
    assert picks[:2] == [0, 6]  # then everything is covered: the rest from rng
    assert len(set(picks)) == 4 and 5 not in picks and set(picks[2:]) <= {1, 2, 3, 4}
    again = {tuple(ProbCoverStrategy().select(pool, 4, np.random.default_rng(s)).tolist()[2:]) for s in range(20)}
    assert len(again) > 1


def test_one_pseudo_label_covers_everything_with_the_first_pick():
    pool = arc_pool()
    pool.class_probs[:] = pool.class_probs[0]
    picks = ProbCoverStrategy().select(pool, 3, np.random.default_rng(0)).tolist()
    assert picks[0] == 0 and len(set(picks)) == 3
