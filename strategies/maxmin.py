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

Variants (paper Table 3 and ours) are the rows of VARIANTS: each a MaxMinVariant
(strategies.maxmin_terms) that names its unary term u, its distances (d_f, d_s or both) and its
scaling ("paper" as above, "balanced" below). The fields the strategy reads (`needs`), its label in
the report and its Strategy class follow from the row; its entry point in pyproject.toml names the
class (tests/strategies/test_maxmin_variants.py checks that they agree), so a new variant is a row
and an entry point (docs/extending.md#writing-a-strategy). With the entropy term alone,
D(x) = u(x)/2 + min_{y in B u L} u(y)/2, whose argmax is always the most uncertain remaining region:
the greedy is exactly top-K entropy, so that variant runs the Entropy strategy. With features alone
it is k-center greedy on normalised features, i.e. CoreSet (the same picks whenever the labelled
set is not empty).

`maxmin_balanced` (ours, not the paper's) keeps Eq. 3 and the greedy but gives the three terms
comparable weight. Under the paper's normalisation the distances to the nearest labelled region
are a few hundredths of their [0, 1] scale while entropy spreads over a quarter of it
(docs/results.md#maxmin-normalisation), so max-min picks mostly what Entropy picks. Here each term
is divided by its spread over this round's candidates: for u the spread of u(x), for d_f and d_s the
spread of each candidate's distance to its nearest labelled region (to the candidates' mean when
nothing is labelled yet), the spread being the 90th minus the 10th percentile.

`maxmin_classbal` (ours) is `maxmin_balanced` with the entropy term u(x) multiplied, before the
balancing, by w(x) = 1 / sqrt(s_c(x) + 1/C): c(x) the class the field sees most in region x (the
argmax of its mean pixel softmax), s_c the share of the labelled pixels that lie in regions of
class c (the field fits those labels, so this reads the labelled set's class mix without reading a
label), C the number of classes. A mIoU weighs every class alike, and uncertainty alone spends the
budget on the frequent classes' boundaries (docs/results.md#built-in-room); class-balanced
acquisition reweights uncertainty by how rarely the region's dominant predicted class has been labelled, as in
active learning for segmentation (Cai et al. 2021, CVPR, class-balanced superpixel selection). The
square root and the 1/C floor are our choices: a class with no labelled pixel weighs sqrt(1 + C s_c)
times as much as one at share s_c, so at most sqrt(C + 1) times a class that holds every label.

`maxmin_rarity` (ours) keeps the greedy of Eq. 3 and the balancing but changes the terms: the unary
term is the class rarity w(x) alone (divided by its maximum), without entropy, and the distance is
d_f alone, without d_s. In Gollapudi and Sharma's objective the unary term is any quality of an
item; here it says how rarely the region's predicted class has been labelled. On our rooms Entropy
picks worse than Random in round 1 and CoreSet, which is d_f alone, is the strongest baseline: this
is CoreSet's covering of the feature space with the class balance that made `maxmin_classbal` lead
on the built-in room (docs/results.md#maxmin-rarity, which also gives the variants with d_s that
measured worse). It reads no entropy, so void, where the field is most uncertain, does not draw it
(docs/results.md#void).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .entropy import top_k
from .greedy import GreedySpace, farthest_first, unlabelled_budget
from .maxmin_terms import MaxMinVariant, balance_terms, maxmin_terms, rare_class_weights  # noqa: F401 (re-exported)

EXACT_PAIR_MAX = 2048

# The variants, in the report's order (paper Table 3's rows, then ours). Columns: name (= entry
# point), label (the report's), unary term, distances, scaling, citation, class (the entry point's).
VARIANTS: dict[str, MaxMinVariant] = {v.name: v for v in (
    MaxMinVariant("entropy_feature", "Entropy+Feature", "entropy", ("feature",), "paper",
                  "paper Table 3", "EntropyFeatureStrategy"),
    MaxMinVariant("entropy_spatial", "Entropy+Spatial", "entropy", ("spatial",), "paper",
                  "paper Table 3", "EntropySpatialStrategy"),
    MaxMinVariant("maxmin", "MaxMin (paper)", "entropy", ("feature", "spatial"), "paper",
                  "paper Sec. III, Eq. 2-3, Alg. 1", "MaxMinStrategy"),
    MaxMinVariant("maxmin_balanced", "MaxMin balanced (ours)", "entropy", ("feature", "spatial"), "balanced",
                  "ours: docs/results.md#maxmin-normalisation", "BalancedMaxMin"),
    MaxMinVariant("maxmin_classbal", "MaxMin class-balanced (ours)", "entropy_x_rarity", ("feature", "spatial"),
                  "balanced", "ours, after Cai et al. 2021: docs/results.md#built-in-room", "ClassBalancedMaxMin"),
    MaxMinVariant("maxmin_rarity", "MaxMin rarity (ours)", "rarity", ("feature",), "balanced",
                  "ours: docs/results.md#maxmin-rarity", "RarityMaxMin"),
)}


class MaxMin(Strategy):
    """Max-min diversification (paper Alg. 1) over the terms of one MaxMinVariant: the class of a
    row of VARIANTS carries its variant, or pass any combination, MaxMin(MaxMinVariant(...))."""

    variant: ClassVar[MaxMinVariant | None] = None

    def __init__(self, variant: MaxMinVariant | None = None):
        if variant is not None:
            self.variant, self.name, self.needs, self.label = variant, variant.name, variant.needs, variant.label
        if self.variant is None:
            raise TypeError("MaxMin needs a MaxMinVariant: MaxMin(MaxMinVariant(...)), or use a class of STRATEGIES")

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, _ = unlabelled_budget(pool, k)
        u, blocks = self.variant.terms(pool, ids)
        return self.select_terms(pool, k, rng, u, blocks)

    def select_terms(self, pool: PoolStats, k: int, rng: np.random.Generator, u, blocks) -> np.ndarray:
        """The greedy of Eq. 3 on given terms: u (or None) and the distance blocks."""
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


def strategy_class(variant: MaxMinVariant) -> type[MaxMin]:
    """The Strategy class of a variant, named `variant.class_name`: its name, needs and label are
    the row's and readable without instantiating (the loop reads `needs` before it scores a pool)."""
    return type(variant.class_name, (MaxMin,), {
        "__module__": __name__,
        "__qualname__": variant.class_name,
        "__doc__": f"{variant.label}: {variant.citation} (strategies.maxmin.VARIANTS).",
        "variant": variant,
        "name": variant.name,
        "needs": variant.needs,
        "label": variant.label,
    })


# name -> class. The entry points in pyproject.toml import the classes by class_name
# (semal_plugin.strategies.maxmin:MaxMinStrategy for `maxmin`, and so on), so they are module names.
STRATEGIES: dict[str, type[MaxMin]] = {name: strategy_class(v) for name, v in VARIANTS.items()}
globals().update({cls.__name__: cls for cls in STRATEGIES.values()})
