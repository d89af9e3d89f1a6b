"""Entropy baseline (paper Sec. IV-C, Table 3 "Entropy"): the K unlabelled regions of highest mean
pixel entropy u(x) (paper Eq. 4). Ties go to the lower region id."""

from __future__ import annotations

import numpy as np

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .greedy import require, unlabelled_budget


def top_k(scores: np.ndarray, ids: np.ndarray, k: int) -> np.ndarray:
    """The k ids of highest score, in descending score order, ties by ascending id."""
    order = np.lexsort((ids, -scores[ids]))
    return ids[order[:k]]


class EntropyStrategy(Strategy):
    name = "entropy"
    label = "Entropy"
    needs = frozenset({"entropy"})

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        if k == 0:
            return np.empty(0, dtype=np.int64)
        return top_k(require(pool, "entropy", self.name), ids, k)
