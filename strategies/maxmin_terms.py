"""The terms of max-min's d' (paper Eq. 3) and `MaxMinVariant`, one declared combination of them.

A variant is a row of strategies.maxmin.VARIANTS: a unary term u, a subset of the distances d_f
(feature) and d_s (spatial), and a scaling. What the strategy reads of the pool (`needs`) follows
from the terms, and strategies.maxmin builds the strategy class from the row. The terms and their
scalings are explained in strategies.maxmin's module docstring; here is how they are computed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .greedy import GreedySpace, require

Unary = Literal["entropy", "entropy_x_rarity", "rarity"]
Distance = Literal["feature", "spatial"]
Scaling = Literal["paper", "balanced"]

DISTANCES: tuple[Distance, ...] = get_args(Distance)  # the order of the blocks in d = d_f + d_s
# The PoolStats fields each term reads (semal_plugin.loop.stats.NEEDS).
UNARY_NEEDS = {
    None: (),
    "entropy": ("entropy",),
    "entropy_x_rarity": ("entropy", "class_probs"),
    "rarity": ("class_probs",),
}
DISTANCE_NEEDS = {"feature": "features", "spatial": "centroids"}


@dataclass(frozen=True)
class MaxMinVariant:
    """One max-min variant: which terms enter d'(x, y) = 1/2 (u(x) + u(y)) + d(x, y) and how they
    are scaled (strategies.maxmin's module docstring)."""

    name: str
    """the strategy's name, the same as its entry point in `semal_plugin.strategies`"""
    label: str
    """what the experiment report calls it (tables and curves)"""
    unary: Unary | None
    """u(x): the region's mean pixel entropy (paper Eq. 4), entropy times class rarity, class rarity
    alone, or None (no unary term)"""
    distances: tuple[Distance, ...]
    """which of d_f ("feature") and d_s ("spatial") d sums (paper Sec. III-B), in that order"""
    scaling: Scaling = "paper"
    """paper: each term normalised to [0, 1] over the pool (Sec. III-B); balanced: then divided by
    its spread over the round's candidates (ours)"""
    citation: str = ""
    """where the combination comes from: the paper's section or table, or ours and its docs page"""
    class_name: str = ""
    """the class the entry point imports, semal_plugin.strategies.maxmin:<class_name>"""

    def __post_init__(self):
        if self.unary not in UNARY_NEEDS:
            raise ValueError(f"max-min variant '{self.name}': unary must be one of {list(UNARY_NEEDS)}, got {self.unary!r}")
        if self.scaling not in get_args(Scaling):
            raise ValueError(f"max-min variant '{self.name}': scaling must be one of {get_args(Scaling)}, got {self.scaling!r}")
        d = tuple(self.distances)
        if d != tuple(x for x in DISTANCES if x in d):  # unknown, repeated or out of order
            raise ValueError(f"max-min variant '{self.name}': distances must be a subset of {DISTANCES} in that order, got {d}")
        if self.unary is None and not d:
            raise ValueError(f"max-min variant '{self.name}' needs at least one term (a unary term or a distance)")
        object.__setattr__(self, "distances", d)

    @property
    def needs(self) -> frozenset[str]:
        """The PoolStats fields the terms read."""
        return frozenset(UNARY_NEEDS[self.unary]) | {DISTANCE_NEEDS[d] for d in self.distances}

    def terms(self, pool: PoolStats, ids: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
        """(u or None, the distance blocks) of d' for the candidates `ids`, scaled as declared."""
        entropy = self.unary in ("entropy", "entropy_x_rarity")
        u, blocks = maxmin_terms(pool, entropy, "feature" in self.distances, "spatial" in self.distances, self.name)
        if self.unary == "entropy_x_rarity":
            u = u * rare_class_weights(pool, self.name)
        elif self.unary == "rarity":
            w = rare_class_weights(pool, self.name)
            u = w / w.max()
        if self.scaling == "balanced" and len(ids):
            u, blocks = balance_terms(u, blocks, ids, np.flatnonzero(pool.labelled))
        return u, blocks


def _unit_diameter(x: np.ndarray) -> np.ndarray:
    """x centred and divided by 2 * max distance to the mean (an upper bound of the diameter)."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean(0)
    bound = 2.0 * float(np.sqrt(np.einsum("ij,ij->i", x, x).max(initial=0.0)))
    return x / bound if bound > 0 else x


def maxmin_terms(pool: PoolStats, use_entropy: bool, use_feature: bool, use_spatial: bool, name: str):
    """The paper-normalised terms of d': (u = entropy / its maximum, or None; the blocks d_f, d_s
    each divided by 2 r)."""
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


SPREAD = (10, 90)  # percentiles whose difference is a term's spread (robust to a few outliers)


def _spread(values: np.ndarray) -> float:
    lo, hi = np.percentile(values, SPREAD)
    return float(hi - lo)


def balance_terms(u: np.ndarray | None, blocks: list[np.ndarray], ids: np.ndarray, centres: np.ndarray):
    """The terms divided by their spreads over the candidates `ids` (the spread of u, and of each
    candidate's distance to its nearest labelled region in each block, to the candidates' mean when
    nothing is labelled); a term without spread (constant) is left as it is."""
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


def rare_class_weights(pool: PoolStats, name: str) -> np.ndarray:
    """[R] w(x) = 1 / sqrt(s_c(x) + 1/C): how rare the class c(x) that the field sees most in region x
    (the argmax of its mean pixel softmax) is among the labelled pixels, s_c being the share of the
    labelled pixels in regions of class c (strategies.maxmin's docstring, `maxmin_classbal`)."""
    p = require(pool, "class_probs", name, width=0)
    cls = p.argmax(1)
    lab = np.asarray(pool.labelled, bool)
    mass = np.bincount(cls[lab], weights=np.asarray(pool.sizes, np.float64)[lab], minlength=p.shape[1])
    share = mass / mass.sum() if mass.sum() > 0 else mass
    return 1.0 / np.sqrt(share[cls] + 1.0 / p.shape[1])
