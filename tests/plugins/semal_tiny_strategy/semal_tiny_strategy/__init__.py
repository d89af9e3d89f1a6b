"""`entropy_round_robin`: visit the frames in turn, taking each frame's most uncertain unlabelled
region (then its second, ...). Deterministic; written only against `semal_plugin.Strategy` and
`semal_plugin.PoolStats`."""

from __future__ import annotations

import numpy as np

from semal_plugin import PoolStats, Strategy


class EntropyRoundRobin(Strategy):
    name = "entropy_round_robin"
    needs = frozenset({"entropy"})

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        if pool.entropy is None:
            raise ValueError("entropy_round_robin needs pool.entropy")
        ids = pool.unlabelled_ids()
        k = max(0, min(int(k), len(ids)))
        # Within each frame by entropy (highest first, ties by id); then rank r of every frame
        # before rank r + 1 of any, frames in ascending order.
        order = ids[np.lexsort((ids, -pool.entropy[ids], pool.frames[ids]))]
        frames = pool.frames[order]
        rank = np.arange(len(order)) - np.searchsorted(frames, frames)
        return order[np.lexsort((frames, rank))][:k].astype(np.int64)
