"""The strategy contract: pure selection over PoolStats arrays, region ids out."""

from __future__ import annotations

from abc import ABC, abstractmethod
from importlib.metadata import entry_points
from typing import ClassVar

import numpy as np

from semal_plugin.errors import InputError
from semal_plugin.stats import PoolStats

STRATEGY_GROUP = "semal_plugin.strategies"


class Strategy(ABC):
    name: ClassVar[str] = ""
    # Which PoolStats fields the controller must compute: a subset of stats.NEEDS.
    needs: ClassVar[frozenset[str]] = frozenset()

    @abstractmethod
    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        """Exactly min(k, #unlabelled) distinct unlabelled region ids, deterministic for an rng state."""


def available_strategies() -> dict[str, object]:
    return {ep.name: ep for ep in entry_points(group=STRATEGY_GROUP)}


def get_strategy(name: str) -> Strategy:
    eps = available_strategies()
    if name not in eps:
        raise InputError(f"unknown strategy '{name}': available are {', '.join(sorted(eps)) or 'none'}")
    cls = eps[name].load()
    if not (isinstance(cls, type) and issubclass(cls, Strategy)):
        raise InputError(f"entry point '{name}' in group {STRATEGY_GROUP} is not a Strategy subclass")
    return cls()
