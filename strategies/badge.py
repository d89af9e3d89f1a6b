"""BADGE (Ash et al., ICLR 2020, "Deep Batch Active Learning by Diverse, Uncertain Gradient Lower
Bounds"): k-means++ seeding on the gradient embeddings of the last layer, per region.

The embedding (paper Sec. 3, Eq. 1): the gradient of the cross-entropy with respect to the last
layer's weights, taken at the class the model predicts (the "hallucinated" label y^ = argmax p):
g = (p - e_y^) h^T, a C x D matrix, h being the last layer's input. Its norm is a lower bound of the
gradient norm under any label (uncertainty), and its direction says what the region would change
(diversity).

What a strategy has of a region here is its PoolStats (docs/extending.md#writing-a-strategy): the
region means of the pixel softmax (`class_probs`) and of the rendered features (`features`, the
composited logits unless a field renders other features). The field's last layer's input (the
semantic head's hidden vector) is not among them, so **h is the region's mean feature**, and the
pooling is **of the factors before the outer product**: g_r = (p_r - e_argmax p_r) h_r^T with p_r
and h_r the region means, not the mean over the region's pixels of (p - e_y^) h^T (PoolStats holds no
per-pixel values). The two agree where a region's pixels agree; the per-pixel pooled matrix would
need scoring to compute it (semal_plugin.loop.scoring) and is not what this strategy reads.

Each g_r is then rank one, so distances need no C*D-dimensional vector (nor a random projection):
    ||g_i - g_j||^2 = |a_i|^2 |h_i|^2 + |a_j|^2 |h_j|^2 - 2 (a_i . a_j)(h_i . h_j),  a = p - e_y^,
C + D products a pair, computed in float64 (the identity's cancellation stays at ~1e-16 of the
norms). The reference code computes BADGE's distances the same way in its rank-one update
(JordanAsh/badge, query_strategies/badge_sampling.py, `distance`).

The batch (paper Alg. 1, step 5; the reference's `init_centers`): k-means++ seeding over the
unlabelled regions only (the labelled ones do not enter, as in the paper). The first centre is the
region of largest embedding norm (as the reference code does; k-means++ proper would sample it,
Arthur and Vassilvitskii 2007); then k - 1 times a region x is drawn with probability
D(x)^2 / sum D^2, D(x) its distance to the nearest chosen centre. When every remaining region has
D = 0 (each equals a centre), the rest are drawn uniformly without replacement from rng (the
reference code stops in a debugger there).

How a draw is made (exact in distribution; the plain loop, which updates every D at every centre,
costs 51,300 x 2,700 distances at the bench's size). The regions are laid out by decreasing norm
in blocks of 256; a block b holds a bound B(x) >= D(x) for each region, the distance to the
nearest of the centres it has seen, and U_b = sum of B^2. Each trial: u1 = rng.random() proposes
the first block whose running sum of U exceeds u1 * sum U; the block is brought up to date with
the centres it has not seen (its E_b = sum of D^2, exact), and accepted if u2 * U_b < E_b
(u2 = rng.random()); an accepted block gives the first region whose running sum of D^2 exceeds
u3 * E_b. A trial accepts block b with probability E_b / sum U, whatever the bounds, so the
accepted draw is x with probability D(x)^2 / sum D^2, which is k-means++'s. A centre whose norm is
farther from a block's norms than the block's largest bound cannot lower a bound there
(||g_x - g_c|| >= | |g_x| - |g_c| |) and is skipped. tests/strategies/test_badge.py checks the picks
against a plain implementation of this rule (every bound recomputed from the materialised C x D
embeddings) and the draw's distribution against k-means++'s D^2 probabilities.
"""

from __future__ import annotations

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .greedy import require, unlabelled_budget

_BLOCK = 256  # regions per block of the D^2 sums that the draw walks
_SINGLE_THREAD_MNK = 1 << 18  # OpenBLAS threads a product of more than M * N * K = 65536 * 4


def gradient_factors(class_probs: np.ndarray) -> np.ndarray:
    """[R, C] a = p - e_argmax(p): the factor of BADGE's last-layer gradient under the predicted
    class (g = a h^T); ties of the argmax go to the lower class id."""
    a = np.array(class_probs, dtype=np.float64)
    a[np.arange(len(a)), a.argmax(1)] -= 1.0
    return a


def kmeanspp_rank_one(a: np.ndarray, h: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding of the rank-one embeddings g_i = a_i h_i^T (module docstring): the first
    centre of largest norm, then D^2 draws, each by rejection from the blocks' upper bounds.
    Returns k distinct row positions in draw order."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    h = np.ascontiguousarray(h, dtype=np.float64)
    n = len(a)
    k = min(int(k), n)
    if k <= 0:
        return np.empty(0, dtype=np.int64)
    sq = np.einsum("ij,ij->i", a, a) * np.einsum("ij,ij->i", h, h)  # |g|^2
    order = np.argsort(-sq, kind="stable")  # blocks of like norm: a block of small ones stays light
    a, h, sq = a[order], h[order], sq[order]
    nb = -(-n // _BLOCK)
    pad = nb * _BLOCK - n
    if pad:  # zero rows of zero weight fill the last block
        a, h = np.vstack([a, np.zeros((pad, a.shape[1]))]), np.vstack([h, np.zeros((pad, h.shape[1]))])
        sq = np.concatenate([sq, np.zeros(pad)])
    d2 = np.empty(nb * _BLOCK)  # B(x)^2: D(x)^2 over the centres its block has seen
    d2v = d2.reshape(nb, _BLOCK)
    av, hv, sqv = a.reshape(nb, _BLOCK, -1), h.reshape(nb, _BLOCK, -1), sq.reshape(nb, _BLOCK)
    seen = np.ones(nb, dtype=np.int64)  # centres block b has seen: the first seen[b]
    picks = np.empty(k, dtype=np.int64)
    ca, ch = np.empty((k, a.shape[1])), np.empty((k, h.shape[1]))  # the centres' a and h
    cq = np.empty(k)  # their |g|^2
    dead = np.zeros(nb * _BLOCK, dtype=bool)  # centres and padding: weight 0 for good
    dead[n:] = True

    norm = np.sqrt(sq)
    lo, hi = norm.reshape(nb, _BLOCK).min(1), norm.reshape(nb, _BLOCK).max(1)
    cn = np.empty(k)  # the centres' |g|
    # Centres per product: small enough that OpenBLAS runs each on one thread (its threaded small
    # products collapse when the cores are busy, as strategies.greedy notes; measured here too).
    chunk = max(8, _SINGLE_THREAD_MNK // (_BLOCK * max(a.shape[1], h.shape[1])))

    def refresh(b, s, e):
        """Block b's bounds with the centres s..e-1 too. A centre c whose norm lies farther than
        max B from the block's range of norms cannot lower any bound (||g_x - g_c|| >= | |g_x| -
        |g_c| |), and is skipped."""
        reach = np.sqrt(d2v[b].max())
        near = np.flatnonzero((cn[s:e] > lo[b] - reach) & (cn[s:e] < hi[b] + reach)) + s
        for c0 in range(0, len(near), chunk):
            cs = near[c0 : c0 + chunk]
            g = (av[b] @ ca[cs].T) * (hv[b] @ ch[cs].T)
            g *= -2.0
            g += cq[cs]
            best = g.min(1)
            best += sqv[b]
            np.maximum(best, 0.0, out=best)
            np.minimum(d2v[b], best, out=d2v[b])

    c = 0  # the largest norm (the first of the order; ties to the lower id)
    picks[0], ca[0], ch[0], cq[0], cn[0] = c, a[c], h[c], sq[c], norm[c]
    d2[:] = np.maximum(sq + sq[c] - 2.0 * (a @ a[c]) * (h @ h[c]), 0.0)
    dead[0] = True
    d2[dead] = 0.0
    bsum = d2v.sum(1)
    m = 1
    while m < k:
        cb = np.cumsum(bsum)
        if not cb[-1] > 0:  # bounds of zero: every remaining region equals a centre
            rest = np.flatnonzero(~dead)
            picks[m:] = rng.choice(rest, size=k - m, replace=False)
            break
        # Propose block b with probability U_b / sum U (U_b = its sum of B^2): the first block whose
        # running sum exceeds u * sum; ...
        b = min(int(np.searchsorted(cb, rng.random() * cb[-1], side="right")), nb - 1)
        while bsum[b] <= 0:  # u * sum rounded up to the sum: the last block of positive mass
            b -= 1
        # ... bring its bounds to D with the centres it has not seen (E_b = its sum of D^2) and
        # accept it with probability E_b / U_b: a block is then taken with probability
        # E_b / sum E, whatever the bounds were; ...
        s = seen[b]
        if s < m:
            refresh(b, s, m)
            d2v[b][dead.reshape(nb, _BLOCK)[b]] = 0.0
            seen[b] = m
        exact = d2v[b].sum()
        accept = rng.random() * bsum[b] < exact
        bsum[b] = exact
        if not accept:
            continue
        # ... and inside it the region x with probability D(x)^2 / E_b (the first whose running sum
        # of D^2 exceeds u * E_b): x overall with probability D(x)^2 / sum D^2.
        cum = np.cumsum(d2v[b])
        i = int(np.searchsorted(cum, rng.random() * cum[-1], side="right"))
        if i >= _BLOCK:
            i = int(np.flatnonzero(d2v[b] > 0)[-1])
        x = b * _BLOCK + i
        picks[m], ca[m], ch[m], cq[m], cn[m] = x, a[x], h[x], sq[x], norm[x]
        m += 1
        dead[x] = True
        d2[x] = 0.0
        bsum[b] = d2v[b].sum()
    return order[picks]


class BadgeStrategy(Strategy):
    name = "badge"
    label = "BADGE"
    needs = frozenset({"features", "class_probs"})

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        if k == 0:
            return np.empty(0, dtype=np.int64)
        p = require(pool, "class_probs", self.name, width=0)[ids]
        h = require(pool, "features", self.name, width=0)[ids]
        return ids[kmeanspp_rank_one(gradient_factors(p), h, k, rng)].astype(np.int64)
