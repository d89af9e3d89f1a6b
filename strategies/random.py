"""Random baseline (paper Sec. IV-C): uniform over the unlabelled regions."""

from __future__ import annotations

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .greedy import unlabelled_budget


class RandomStrategy(Strategy):
    name = "random"
    label = "Random"
    needs = frozenset()

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        return rng.choice(ids, size=k, replace=False).astype(np.int64)
