"""The strategy contract: pure selection over PoolStats arrays, region ids out."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from semal_plugin.loop.stats import PoolStats
from semal_plugin.plugins import STRATEGY_GROUP, load_plugin


class Strategy(ABC):
    name: ClassVar[str] = ""
    """the entry-point name in `semal_plugin.strategies`"""
    needs: ClassVar[frozenset[str]] = frozenset()
    """which PoolStats fields the controller must compute: a subset of semal_plugin.loop.stats.NEEDS"""
    label: ClassVar[str] = ""
    """what the experiment report calls the strategy in its tables and curves (empty: its name)"""

    @abstractmethod
    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        """Exactly min(k, #unlabelled) distinct unlabelled region ids, deterministic for an rng state."""


def get_strategy(name: str) -> Strategy:
    """A new instance of the strategy registered as `name` (entry-point group `semal_plugin.strategies`)."""
    return load_plugin(STRATEGY_GROUP, name, Strategy)()
