"""badge: the gradient embedding by hand, the picks against a plain implementation of the draw rule
on materialised C x D embeddings, and the draws' distribution against k-means++'s D^2 rule."""

from __future__ import annotations

import numpy as np
import pytest
from test_strategies import make_pool

from semal_plugin.strategies.badge import BadgeStrategy, gradient_factors

BLOCK = 256  # the strategy's block of regions (strategies/badge.py, _BLOCK)


def embeddings(p, h):
    """[n, C*D] the materialised g = (p - e_argmax p) h^T, row by row."""
    out = []
    for pi, hi in zip(np.asarray(p, np.float64), np.asarray(h, np.float64)):
        a = pi.copy()
        a[int(np.argmax(pi))] -= 1.0
        out.append(np.outer(a, hi).ravel())
    return np.array(out)


def naive_badge(p, h, k, rng):
    """The strategy's draw rule (strategies/badge.py's docstring), every bound recomputed from the
    materialised embeddings: blocks of 256 in decreasing norm, bound = squared distance to the
    nearest of the centres a block has seen; propose a block by its bound sum, refresh it, accept
    with probability exact / bound, then a region by its D^2. Positions into p, h."""
    g = embeddings(p, h)
    n = len(g)
    norms = (g**2).sum(1)
    order = sorted(range(n), key=lambda i: (-norms[i], i))
    blocks = [order[s : s + BLOCK] for s in range(0, n, BLOCK)]
    centres = [order[0]]
    seen = [1] * len(blocks)
    dead = {order[0]}

    def bound(x, upto):
        return 0.0 if x in dead else min(float(((g[x] - g[c]) ** 2).sum()) for c in centres[:upto])

    bounds = {x: bound(x, 1) for x in order}
    while len(centres) < k:
        sums = [sum(bounds[x] for x in b) for b in blocks]
        total = sum(sums)
        if total <= 0:
            rest = [x for x in order if x not in dead]
            return [order.index(c) for c in centres], rest, k - len(centres)
        target, run, bi = rng.random() * total, 0.0, None
        for i, s in enumerate(sums):
            run += s
            if run > target:
                bi = i
                break
        bi = bi if bi is not None else max(i for i, s in enumerate(sums) if s > 0)
        blk = blocks[bi]
        for x in blk:
            bounds[x] = bound(x, len(centres))
        seen[bi] = len(centres)
        exact = sum(bounds[x] for x in blk)
        if not rng.random() * sums[bi] < exact:
            continue
        target, run, pick = rng.random() * exact, 0.0, None
        for x in blk:
            run += bounds[x]
            if run > target:
                pick = x
                break
        pick = pick if pick is not None else [x for x in blk if bounds[x] > 0][-1]
        centres.append(pick)
        dead.add(pick)
        bounds[pick] = 0.0
    return centres, [], 0


def naive_picks(pool, k, rng):
    ids = pool.unlabelled_ids()
    centres, rest, more = naive_badge(pool.class_probs[ids], pool.features[ids], k, rng)
    if more:  # every remaining region equals a centre: uniform over the rest, in norm order
        g = embeddings(pool.class_probs[ids], pool.features[ids])
        norms = (g**2).sum(1)
        order = sorted(range(len(g)), key=lambda i: (-norms[i], i))
        pos = rng.choice(np.array([order.index(x) for x in rest]), size=more, replace=False)
        centres = centres + [order[int(p)] for p in pos]
    return ids[np.asarray(centres, dtype=np.int64)].tolist()


def test_gradient_factor_and_rank_one_distance_by_hand():
    p = np.array([[0.5, 0.3, 0.2], [0.1, 0.1, 0.8], [0.4, 0.4, 0.2]])
    a = gradient_factors(p)  # p - e_argmax; the tie of row 2 goes to class 0
    np.testing.assert_allclose(a, [[-0.5, 0.3, 0.2], [0.1, 0.1, -0.2], [-0.6, 0.4, 0.2]], atol=1e-15)
    h = np.array([[1.0, 2.0], [0.0, -1.0], [3.0, 0.5]])
    g = embeddings(p, h)
    for i in range(3):
        for j in range(3):
            identity = (a[i] @ a[i]) * (h[i] @ h[i]) + (a[j] @ a[j]) * (h[j] @ h[j]) - 2 * (a[i] @ a[j]) * (h[i] @ h[j])
            assert identity == pytest.approx(((g[i] - g[j]) ** 2).sum(), abs=1e-12)


@pytest.mark.parametrize("n,k,seed", [(40, 8, 0), (55, 12, 1), (700, 40, 2), (900, 120, 3)])
def test_picks_equal_the_plain_rule_on_materialised_embeddings(n, k, seed):
    # 700 and 900 regions: three and four blocks, so proposals are rejected and bounds go stale.
    rng = np.random.default_rng(seed)
    pool = make_pool(n, rng, feature_dim=4)
    pool.class_probs = rng.dirichlet(np.full(5, 0.7), n).astype(np.float32)
    picks = BadgeStrategy().select(pool, k, np.random.default_rng(10 + seed))
    assert picks.tolist() == naive_picks(pool, k, np.random.default_rng(10 + seed))


def test_labelled_regions_do_not_enter():
    rng = np.random.default_rng(4)
    pool = make_pool(60, rng)
    picks = BadgeStrategy().select(pool, 10, np.random.default_rng(0))
    lab = np.flatnonzero(pool.labelled)
    pool.features[lab] = rng.standard_normal((len(lab), pool.features.shape[1])).astype(np.float32) * 50
    pool.class_probs[lab] = np.float32(1.0 / pool.class_probs.shape[1])
    assert BadgeStrategy().select(pool, 10, np.random.default_rng(0)).tolist() == picks.tolist()


def hand_pool():
    """Four unlabelled regions, 2 classes, features along one axis: g_i is a_i, up to the axis."""
    from semal_plugin.loop.stats import PoolStats

    p = np.array([[0.5, 0.5], [0.9, 0.1], [0.2, 0.8], [1.0, 0.0]], dtype=np.float32)
    # a = p - e_argmax: (-0.5, 0.5), (-0.1, 0.1), (0.2, -0.2), (0, 0); norms 0.71, 0.14, 0.28, 0
    h = np.array([[1.0, 0.0]] * 4, dtype=np.float32)
    return PoolStats(frames=np.zeros(4, int), sizes=np.full(4, 10), labelled=np.zeros(4, bool), features=h, class_probs=p)


def test_known_answer_first_centre_and_second_draw_probabilities():
    pool = hand_pool()
    # The first centre is region 0 (largest |a| |h|); then D^2 to it: 0.32, 0.98, 0.50 (sum 1.8).
    expect = np.array([0.32, 0.98, 0.50]) / 1.8
    draws = np.zeros(4)
    trials = 6000
    for s in range(trials):
        picks = BadgeStrategy().select(pool, 2, np.random.default_rng(s))
        assert picks[0] == 0
        draws[picks[1]] += 1
    assert draws[0] == 0
    assert draws[1:] / trials == pytest.approx(expect, abs=0.02)  # 4.5 standard errors or more


def test_known_answer_regions_equal_to_a_centre_are_never_drawn():
    pool = hand_pool()
    pool.class_probs[1] = pool.class_probs[0]  # regions 0, 1 and 3 alike, region 2 apart
    pool.class_probs[3] = pool.class_probs[0]
    for s in range(50):  # after region 0, only region 2 is away from it
        assert BadgeStrategy().select(pool, 2, np.random.default_rng(s)).tolist() == [0, 2]


def test_draws_follow_kmeanspp_over_several_blocks():
    # 600 regions = 3 blocks; the third draw sees stale bounds in the blocks the second left alone.
    rng = np.random.default_rng(9)
    n = 600
    p = rng.dirichlet(np.full(3, 0.5), n)
    h = rng.standard_normal((n, 2)) + 2.0
    g = embeddings(p, h)
    d2 = ((g[:, None, :] - g[None, :, :]) ** 2).sum(-1)
    c0 = int(np.argmax((g**2).sum(1)))
    # exact P(third draw = x) = sum_y P(second = y) min(d2[x, c0], d2[x, y]) / sum of those
    p2 = d2[c0] / d2[c0].sum()
    p3 = np.zeros(n)
    for y in np.flatnonzero(p2 > 0):
        m = np.minimum(d2[c0], d2[y])
        m[y] = 0.0
        p3 += p2[y] * m / m.sum()
    groups = np.argsort(np.argsort(-(g**2).sum(1))) // 100  # six groups of 100 by norm rank
    from semal_plugin.loop.stats import PoolStats

    pool = PoolStats(frames=np.zeros(n, int), sizes=np.full(n, 10), labelled=np.zeros(n, bool),
                     features=h.astype(np.float32), class_probs=p.astype(np.float32))
    pool.features, pool.class_probs = h, p  # float64: the same embeddings as the reference
    trials = 3000
    hits = np.zeros(6)
    for s in range(trials):
        picks = BadgeStrategy().select(pool, 3, np.random.default_rng(s))
        assert picks[0] == c0
        hits[groups[picks[2]]] += 1
    expect = np.bincount(groups, weights=p3, minlength=6)
    se = np.sqrt(expect * (1 - expect) / trials)
    assert np.all(np.abs(hits / trials - expect) <= 4.5 * se + 1e-3)


def test_when_every_remaining_region_equals_a_centre_the_rest_is_uniform_and_distinct():
    pool = hand_pool()
    pool.class_probs[:] = pool.class_probs[0]  # all four alike: D = 0 after the first centre
    seen = set()
    for s in range(40):
        picks = BadgeStrategy().select(pool, 3, np.random.default_rng(s)).tolist()
        assert picks[0] == 0 and len(set(picks)) == 3
        seen.add(tuple(picks[1:]))
    assert len(seen) > 1  # drawn from rng, not a fixed order
