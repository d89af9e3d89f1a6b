"""Max-min diversification with a 3D geometric constraint: the paper's method (Sec. III, Alg. 1).

Objective (paper Eq. 2, Gollapudi & Sharma 2009): f(B) = min_{x in B} u(x) + min_{x,y in B} d(x, y),
solved by the 2-approximation greedy on d'(x, y) = 1/2 (u(x) + u(y)) + d(x, y) (paper Eq. 3):
D(x) = min_{y in B u L} d'(x, y) as a running minimum, K times argmax over U (strategies.greedy).
d = d_f + d_s (Sec. III-B): feature distance of the mean rendered logits, spatial distance of the
region centroids.

Normalisation to [0, 1] (Sec. III-B, "normalized to [0, 1] before summation"), over all regions of
the pool (labelled ones are centres too):
  - u is divided by its maximum over the pool: 0 stays "certain", the most uncertain region is 1.
  - d_f and d_s are divided by 2 r, r = the largest distance of a point to the pool mean. By the
    triangle inequality through the mean, 2 r bounds every pairwise distance, so the normalised
    distances lie in [0, 1], and 2 r is at most twice the true diameter (the mean lies in the
    convex hull, so r <= diameter). That costs O(n f); the exact maximum pairwise distance is
    O(n^2 f) and would dominate the whole selection.

Start with an empty labelled set: the Gollapudi-Sharma greedy begins with the pair of largest d'.
Exact for pools of up to EXACT_PAIR_MAX candidates (an n^2 matrix); above that the O(n) double
sweep: s0 = the most uncertain region (an rng-chosen one without the entropy term), a = argmax
d'(., s0), b = argmax d'(., a). Any start keeps the 2-approximation of min_{x,y in B} d'(x, y).
The pair is returned in order of decreasing u.

Variants (paper Table 3): the switches use_entropy / use_feature / use_spatial. With the entropy
term alone, D(x) = u(x)/2 + min_{y in B u L} u(y)/2, whose argmax is always the most uncertain
remaining region: the greedy is exactly top-K entropy, so that variant runs the Entropy strategy.
With features alone it is k-center greedy on normalised features, i.e. CoreSet (the same picks
whenever the labelled set is not empty).

`maxmin_balanced` (ours, not the paper's) keeps Eq. 3 and the greedy but gives the three terms
comparable weight. Under the paper's normalisation the distances to the nearest labelled region
are a few hundredths of their [0, 1] scale while entropy spreads over a quarter of it (README, "the
paper's Table 1, reproduced or not"), so max-min picks mostly what Entropy picks. Here each term is
divided by its spread over this round's candidates: for u the spread of u(x), for d_f and d_s the
spread of each candidate's distance to its nearest labelled region (to the candidates' mean when
nothing is labelled yet), the spread being the 90th minus the 10th percentile.

`maxmin_classbal` (ours) is `maxmin_balanced` with the entropy term u(x) multiplied, before the
balancing, by w(x) = 1 / sqrt(s_c(x) + 1/C): c(x) the class the field sees most in region x (the
argmax of its mean pixel softmax), s_c the share of the labelled pixels that lie in regions of
class c (the field fits those labels, so this reads the labelled set's class mix without reading a
label), C the number of classes. A mIoU weighs every class alike, and uncertainty alone spends the
budget on the frequent classes' boundaries (README, "What does not"); class-balanced acquisition
reweights uncertainty by how rarely the region's dominant predicted class has been labelled, as in
active learning for segmentation (Cai et al. 2021, CVPR, class-balanced superpixel selection). The
square root and the 1/C floor are our choices: a class with no labelled pixel weighs sqrt(1 + C s_c)
times as much as one at share s_c, so at most sqrt(C + 1) times a class that holds every label.

`maxmin_rarity` (ours) keeps the greedy of Eq. 3 and the balancing but changes the terms: the unary
term is the class rarity w(x) alone (divided by its maximum), without entropy, and the distance is
d_f alone, without d_s. In Gollapudi and Sharma's objective the unary term is any quality of an
item; here it says how rarely the region's predicted class has been labelled. On our rooms Entropy
picks worse than Random in round 1 and CoreSet, which is d_f alone, is the strongest baseline: this
is CoreSet's covering of the feature space with the class balance that made `maxmin_classbal` lead
on the built-in room (README, "Max-min on rarity", which also gives the variants with d_s that
measured worse). It reads no entropy, so void, where the field is most uncertain, does not draw it
(README, "Void").
"""

from __future__ import annotations

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .entropy import top_k
from .greedy import GreedySpace, farthest_first, require, unlabelled_budget

EXACT_PAIR_MAX = 2048


def _unit_diameter(x: np.ndarray) -> np.ndarray:
    """x centred and divided by 2 * max distance to the mean (an upper bound of the diameter)."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean(0)
    bound = 2.0 * float(np.sqrt(np.einsum("ij,ij->i", x, x).max(initial=0.0)))
    return x / bound if bound > 0 else x


def maxmin_terms(pool: PoolStats, use_entropy: bool, use_feature: bool, use_spatial: bool, name: str):
    """The normalised terms of d' (see module docstring): (u in [0, 1] or None, list of blocks)."""
    u = None
    if use_entropy:
        e = require(pool, "entropy", name).astype(np.float64)
        top = float(e.max(initial=0.0))
        u = e / top if top > 0 else np.zeros_like(e)
    blocks = []
    if use_feature:
        blocks.append(_unit_diameter(require(pool, "features", name, width=0)))
    if use_spatial:
        blocks.append(_unit_diameter(require(pool, "centroids", name, width=3)))
    return u, blocks


def _needs(use_entropy: bool, use_feature: bool, use_spatial: bool) -> frozenset[str]:
    return frozenset(
        n for n, on in (("entropy", use_entropy), ("features", use_feature), ("centroids", use_spatial)) if on
    )


class MaxMin(Strategy):
    """Max-min diversification over any non-empty combination of the three terms."""

    name = "maxmin"
    needs = _needs(True, True, True)

    def __init__(self, use_entropy: bool = True, use_feature: bool = True, use_spatial: bool = True):
        if not (use_entropy or use_feature or use_spatial):
            raise ValueError("MaxMin needs at least one of use_entropy, use_feature, use_spatial")
        self.use_entropy, self.use_feature, self.use_spatial = use_entropy, use_feature, use_spatial
        parts = [p for p, on in (("entropy", use_entropy), ("feature", use_feature), ("spatial", use_spatial)) if on]
        self.name = "maxmin" if len(parts) == 3 else "_".join(parts)
        self.needs = _needs(use_entropy, use_feature, use_spatial)

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        u, blocks = maxmin_terms(pool, self.use_entropy, self.use_feature, self.use_spatial, self.name)
        return self.select_terms(pool, k, rng, u, blocks)

    def select_terms(self, pool: PoolStats, k: int, rng: np.random.Generator, u, blocks) -> np.ndarray:
        """The greedy of Eq. 3 on given terms: u in [0, 1] (or None) and the distance blocks."""
        ids, k = unlabelled_budget(pool, k)
        if k == 0:
            return np.empty(0, dtype=np.int64)
        if not blocks:  # entropy alone: exactly top-K entropy (module docstring)
            return top_k(u, ids, k)
        space = GreedySpace(blocks, None if u is None else 0.5 * u)
        centres = np.flatnonzero(pool.labelled)
        if len(centres):
            return farthest_first(space, centres, ids, k)
        pair = self._start_pair(space, u, ids, rng)[:k]
        rest = farthest_first(space, pair, np.setdiff1d(ids, pair), k - len(pair))
        return np.concatenate([pair, rest]).astype(np.int64)

    @staticmethod
    def _start_pair(space: GreedySpace, u: np.ndarray | None, ids: np.ndarray, rng) -> np.ndarray:
        """The pair of largest d' among the candidates (exact, or the double sweep for large pools)."""
        if len(ids) == 1:
            return ids.copy()
        if len(ids) <= EXACT_PAIR_MAX:
            d = space.pairwise(ids, ids)
            np.fill_diagonal(d, -np.inf)
            a, b = np.unravel_index(int(np.argmax(d)), d.shape)
            a, b = int(ids[a]), int(ids[b])
        else:
            s0 = int(ids[np.argmax(u[ids])]) if u is not None else int(ids[rng.integers(len(ids))])
            d = space.to_one(ids, s0)
            d[ids == s0] = -np.inf
            a = int(ids[np.argmax(d)])
            d = space.to_one(ids, a)
            d[ids == a] = -np.inf
            b = int(ids[np.argmax(d)])
        if u is not None and u[b] > u[a]:
            a, b = b, a
        return np.array([a, b], dtype=np.int64)


SPREAD = (10, 90)  # percentiles whose difference is a term's spread (robust to a few outliers)


def _spread(values: np.ndarray) -> float:
    lo, hi = np.percentile(values, SPREAD)
    return float(hi - lo)


def balance_terms(u: np.ndarray | None, blocks: list[np.ndarray], ids: np.ndarray, centres: np.ndarray):
    """The terms divided by their spreads over the candidates `ids` (module docstring); a term
    without spread (constant) is left as it is."""
    if u is not None:
        s = _spread(u[ids])
        u = u / s if s > 0 else u
    out = []
    for b in blocks:
        if len(centres):
            d = np.sqrt(GreedySpace([b]).min_to(ids, centres))  # one block: squared distances
        else:
            d = np.linalg.norm(b[ids] - b[ids].mean(0), axis=1)
        s = _spread(d)
        out.append(b / s if s > 0 else b)
    return u, out


class BalancedMaxMin(MaxMin):
    """Max-min with each term scaled to comparable weight (module docstring): ours, not the paper's."""

    name = "maxmin_balanced"
    needs = _needs(True, True, True)

    def __init__(self, use_entropy: bool = True, use_feature: bool = True, use_spatial: bool = True):
        super().__init__(use_entropy, use_feature, use_spatial)
        self.name, self.needs = type(self).name, type(self).needs

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, _ = unlabelled_budget(pool, k)
        u, blocks = maxmin_terms(pool, self.use_entropy, self.use_feature, self.use_spatial, self.name)
        u, blocks = balance_terms(self.unary(pool, u), blocks, ids, np.flatnonzero(pool.labelled))
        return self.select_terms(pool, k, rng, u, blocks)

    def unary(self, pool: PoolStats, u: np.ndarray | None) -> np.ndarray | None:
        """The unary term before the balancing, from u (normalised entropy or None): as it is."""
        return u


def rare_class_weights(pool: PoolStats, name: str) -> np.ndarray:
    """[R] w(x) = 1 / sqrt(s_c(x) + 1/C): how rare the class c(x) that the field sees most in region x
    (the argmax of its mean pixel softmax) is among the labelled pixels, s_c being the share of the
    labelled pixels in regions of class c (module docstring, `maxmin_classbal`)."""
    p = require(pool, "class_probs", name, width=0)
    cls = p.argmax(1)
    lab = np.asarray(pool.labelled, bool)
    mass = np.bincount(cls[lab], weights=np.asarray(pool.sizes, np.float64)[lab], minlength=p.shape[1])
    share = mass / mass.sum() if mass.sum() > 0 else mass
    return 1.0 / np.sqrt(share[cls] + 1.0 / p.shape[1])


class ClassBalancedMaxMin(BalancedMaxMin):
    """maxmin_balanced with its entropy term weighted toward rare classes (module docstring): ours."""

    name = "maxmin_classbal"
    needs = _needs(True, True, True) | {"class_probs"}

    def unary(self, pool: PoolStats, u: np.ndarray) -> np.ndarray:
        return u * rare_class_weights(pool, self.name)


class RarityMaxMin(BalancedMaxMin):
    """Max-min of class rarity and feature distance, balanced (module docstring): ours."""

    name = "maxmin_rarity"
    needs = _needs(False, True, False) | {"class_probs"}

    def __init__(self):
        super().__init__(use_entropy=False, use_feature=True, use_spatial=False)

    def unary(self, pool: PoolStats, u: None) -> np.ndarray:
        w = rare_class_weights(pool, self.name)
        return w / w.max()


class MaxMinStrategy(MaxMin):
    """Entropy + feature + spatial: the paper's method."""

    name = "maxmin"
    needs = _needs(True, True, True)

    def __init__(self):
        super().__init__(True, True, True)


class EntropyFeatureStrategy(MaxMin):
    """Paper Table 3, "Entropy+Feature"."""

    name = "entropy_feature"
    needs = _needs(True, True, False)

    def __init__(self):
        super().__init__(True, True, False)


class EntropySpatialStrategy(MaxMin):
    """Paper Table 3, "Entropy+Spatial"."""

    name = "entropy_spatial"
    needs = _needs(True, False, True)

    def __init__(self):
        super().__init__(True, False, True)
