"""CoreSet baseline (Sener & Savarese 2018; paper Sec. IV-C): k-center greedy on region features.

min_d(x) = min over labelled centres c of ||F(x) - F(c)||; repeat K times: pick argmax min_d, update
min_d with the new centre (strategies.greedy). The widely copied reference starts at index 0 when
nothing is labelled; here the first centre is an rng-chosen unlabelled region.
"""

from __future__ import annotations

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .greedy import GreedySpace, farthest_first, require, unlabelled_budget


class CoreSetStrategy(Strategy):
    name = "coreset"
    label = "CoreSet"
    needs = frozenset({"features"})

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        if k == 0:
            return np.empty(0, dtype=np.int64)
        space = GreedySpace([require(pool, "features", self.name, width=0)])
        centres = np.flatnonzero(pool.labelled)
        if len(centres):
            return farthest_first(space, centres, ids, k)
        start = int(ids[rng.integers(len(ids))])
        rest = farthest_first(space, np.array([start]), ids[ids != start], k - 1)
        return np.concatenate([[start], rest]).astype(np.int64)
