"""ProbCover (Yehuda, Dekel, Hacohen and Weinshall, NeurIPS 2022, "Active Learning Through a
Covering Lens"): greedy maximum coverage of the pool by balls of radius delta in feature space.

The embedding: each region's mean rendered feature (PoolStats.features; the composited logits
unless the field renders others), divided by its Euclidean norm, as the paper's self-supervised
features are (Sec. 4.1). The paper's balls are open: y is covered by x when ||x - y|| < delta.

The greedy (paper Alg. 1; the reference code, avihu111/TypiClust, deep-al/pycls/al/prob_cover.py,
`select_samples`): over the graph with an edge x -> y for ||x - y|| < delta on every region of the
pool (labelled ones included), first mark as covered every region within delta of a labelled one,
then K times take the unlabelled region whose ball holds the most uncovered regions (ties to the
lower region id) and mark its ball covered. When nothing uncovered is left (full coverage), the
rest of the batch is drawn uniformly from the remaining unlabelled regions with rng (the reference
would keep taking index 0).

delta (paper Sec. 4.2): the largest delta whose purity is at least alpha = 0.95, purity being the
share of regions x whose ball holds only regions of x's pseudo-label. A ball is pure exactly when
r(x), the distance from x to the nearest region of another pseudo-label, is >= delta, so the
largest such delta is an order statistic of r (no grid of deltas to try): with r sorted, the
ceil(alpha m)-th largest of m values. Two departures, both for the cost at 54,000 regions on a CPU:
  - the pseudo-labels are the field's own predicted classes (argmax of the region's mean softmax,
    PoolStats.class_probs), not k-means with K = the number of classes on the features: the paper's
    k-means stands in for the classes of a self-supervised embedding that has no classifier, while
    the field is a classifier of these very features (they are its logits by default);
  - r is computed for a seeded sample of PURITY_SAMPLE regions (all of them in smaller pools), so
    delta is the sample's order statistic (the share's standard error at 1,000 samples and alpha =
    0.95 is 0.7 points).

The graph is built exactly, in tiles of pairs (||x - y||^2 from one float32 product on centred
data, as strategies.greedy does), keeping the pairs closer than delta (1 - MARGIN): delta is itself
the distance of a pair (the order statistic above), which the open ball leaves out, and float32
could not tell it from delta. Each pair is decided once, so the graph is symmetric. Its size, and
the time, grow with the number of regions in a ball: on a pool whose features do not separate (the
`bench select` pool's Gaussian logits) the balls hold hundreds of regions (docs/performance.md).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .greedy import require, unlabelled_budget

ALPHA = 0.95  # the purity delta must keep (paper Sec. 4.2)
PURITY_SAMPLE = 1000  # regions whose purity decides delta
MARGIN = 1e-5  # float32 distances: a pair within this share of delta counts as outside the ball
# Pairwise tiles of 128 x 64: each product stays under OpenBLAS's threading size (its threaded small
# products collapse when the cores are busy: 8.3 s against 1.4 s for 13,500 regions with 2 threads;
# one thread runs both tilings at the same speed, 1.3-1.4 s).
_ROWS, _COLS = 128, 64


def unit_features(features: np.ndarray) -> np.ndarray:
    """[R, D] float64 rows divided by their norm (zero rows stay zero)."""
    x = np.asarray(features, dtype=np.float64)
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return np.divide(x, n, out=np.zeros_like(x), where=n > 0)


def _gram_form(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z, w (float32) with ||x_i - x_j||^2 = z_i . w_j (on centred data; strategies.greedy)."""
    x = x - x.mean(0)
    sq = np.einsum("ij,ij->i", x, x)
    z = np.hstack([x, sq[:, None], np.ones((len(x), 1))]).astype(np.float32)
    w = np.hstack([-2.0 * x, np.ones((len(x), 1)), sq[:, None]]).astype(np.float32)
    return z, w


def _tiles(n: int, rows: np.ndarray):
    """(row block, column offset) tiles of _ROWS x _COLS: the products stay in cache."""
    for s in range(0, len(rows), _ROWS):
        for c in range(0, n, _COLS):
            yield s, c


def purity_delta(x: np.ndarray, pseudo: np.ndarray, rows: np.ndarray, alpha: float = ALPHA) -> float:
    """The largest delta with purity >= alpha over `rows`: the ceil(alpha m)-th largest r(x), r(x)
    = distance from x to the nearest region of another pseudo-label (inf when there is none)."""
    z, w = _gram_form(x)
    zt = np.ascontiguousarray(z.T)
    r2 = np.full(len(rows), np.inf, dtype=np.float32)
    for s, c in _tiles(len(x), rows):
        blk = rows[s : s + _ROWS]
        d2 = w[blk] @ zt[:, c : c + _COLS]
        d2[pseudo[blk][:, None] == pseudo[None, c : c + _COLS]] = np.inf
        np.minimum(r2[s : s + _ROWS], d2.min(1), out=r2[s : s + _ROWS])
    r = np.sqrt(np.maximum(r2.astype(np.float64), 0.0))
    need = int(np.ceil(alpha * len(r) - 1e-9))  # balls that must be pure
    return float(np.sort(r)[::-1][need - 1]) if need >= 1 else float("inf")


def ball_graph(x: np.ndarray, delta: float) -> sp.csr_matrix:
    """[R, R] boolean CSR: (i, j) for ||x_i - x_j|| < delta (the diagonal included), symmetric."""
    n = len(x)
    z, w = _gram_form(x)
    zt = np.ascontiguousarray(z.T)
    lim = np.float32((delta * (1.0 - MARGIN)) ** 2)
    rs, cs = [], []
    for s, c in _tiles(n, np.arange(n)):
        if c + _COLS <= s:  # below the diagonal: the pair comes from (j, i)
            continue
        r, col = np.nonzero(w[s : s + _ROWS] @ zt[:, c : c + _COLS] < lim)
        r, col = r + s, col + c
        keep = r < col  # one float32 value decides both (i, j) and (j, i): the graph is symmetric
        rs.append(r[keep])
        cs.append(col[keep])
    i, j = np.concatenate(rs), np.concatenate(cs)
    diag = np.arange(n)
    i, j = np.concatenate([i, j, diag]), np.concatenate([j, i, diag])
    return sp.csr_matrix((np.ones(len(i), dtype=bool), (i, j)), shape=(n, n))


def _neighbours(indptr: np.ndarray, indices: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The concatenated CSR rows `rows` (their column ids), without a Python loop."""
    starts, lens = indptr[rows], indptr[rows + 1] - indptr[rows]
    offsets = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
    return indices[np.arange(int(lens.sum())) + offsets]


def max_coverage(graph: sp.csr_matrix, labelled: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """ProbCover's greedy on a symmetric ball graph (module docstring): k unlabelled ids."""
    n = graph.shape[0]
    indptr, indices = graph.indptr, graph.indices
    covered = np.zeros(n, dtype=bool)
    lab = np.flatnonzero(labelled)
    if len(lab):
        covered[graph[lab].indices] = True
    # degree(x) = uncovered regions in x's ball; the graph is symmetric, so covering y lowers the
    # degree of every x in y's ball by one.
    degree = np.asarray(graph[:, ~covered].sum(1)).ravel().astype(np.int64) if covered.any() else np.diff(indptr)
    degree = degree.astype(np.int64)
    degree[labelled] = -1  # never a pick
    picks = []
    taken = np.asarray(labelled, bool).copy()
    for _ in range(k):
        x = int(np.argmax(degree))
        if degree[x] <= 0:  # full coverage: the rest uniformly from rng
            rest = np.flatnonzero(~taken)
            picks.extend(rng.choice(rest, size=k - len(picks), replace=False).tolist())
            break
        picks.append(x)
        taken[x] = True
        ball = indices[indptr[x] : indptr[x + 1]]
        new = ball[~covered[ball]]
        covered[new] = True
        if len(new):
            degree -= np.bincount(_neighbours(indptr, indices, new), minlength=n)
        degree[taken] = -1
    return np.asarray(picks, dtype=np.int64)


class ProbCoverStrategy(Strategy):
    name = "probcover"
    label = "ProbCover"
    needs = frozenset({"features", "class_probs"})

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        if k == 0:
            return np.empty(0, dtype=np.int64)
        x = unit_features(require(pool, "features", self.name, width=0))
        pseudo = require(pool, "class_probs", self.name, width=0).argmax(1)
        n = len(x)
        rows = np.arange(n) if n <= PURITY_SAMPLE else np.sort(rng.choice(n, PURITY_SAMPLE, replace=False))
        delta = purity_delta(x, pseudo, rows)
        if not np.isfinite(delta):  # one pseudo-label: every ball holds the whole pool
            first = ids[:1] if not pool.labelled.any() else ids[:0]
            rest = rng.choice(np.setdiff1d(ids, first), size=k - len(first), replace=False)
            return np.concatenate([first, rest]).astype(np.int64)
        return max_coverage(ball_graph(x, delta), pool.labelled, k, rng)
