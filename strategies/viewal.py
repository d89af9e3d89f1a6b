"""ViewAL baseline (Siddiqui et al. 2020; paper Sec. IV-C).

Selection rule over the cross-view statistics of semal_plugin.views:
  visit the regions by view entropy VE, descending; for each one not yet labelled, picked or
  marked, the candidates are itself and the unmarked, unlabelled regions of *other* frames that
  overlap it by more than `overlap` (25%, coverage in either direction: overlap[a, b] or
  overlap[b, a]); the winner is the candidate of highest view divergence VD (ties: lower id);
  mark every candidate and every region overlapping the winner by more than `overlap` (either
  direction, as the reference does); stop after K picks.
Exactly K: when every region is labelled, picked or marked before K picks, the remaining picks are
the unlabelled, unpicked regions of highest VE (the rule has nothing left to say about them).
Not copied from the reference: its int32 VD array (which truncated the scores) and the mixed-up
index in the marking of the winner's overlaps.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from semal_plugin.loop.stats import PoolStats

from .base import Strategy
from .entropy import top_k
from .greedy import unlabelled_budget

# Regions examined per vectorised scan for the next unmarked one in VE order.
_SCAN = 256


class ViewALStrategy(Strategy):
    name = "viewal"
    label = "ViewAL"
    needs = frozenset({"views"})

    def __init__(self, overlap: float = 0.25):
        self.overlap = float(overlap)

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        if k == 0:
            return np.empty(0, dtype=np.int64)
        ve, vd, both = self._inputs(pool)
        labelled = np.asarray(pool.labelled, dtype=bool)
        frames = np.asarray(pool.frames)
        order = np.lexsort((np.arange(len(ve)), -ve))  # VE descending, ties by id
        marked = labelled.copy()  # labelled regions are never candidates
        picked = np.zeros(len(ve), dtype=bool)
        picks = []
        indptr, indices, data = both.indptr, both.indices, both.data
        pos = 0
        while len(picks) < k and pos < len(order):
            # Next region in VE order that is neither labelled, picked nor marked (vectorised scan).
            window = order[pos : pos + _SCAN]
            free = np.flatnonzero(~marked[window])
            if len(free) == 0:
                pos += len(window)
                continue
            r = int(window[free[0]])
            pos += int(free[0]) + 1
            nb = indices[indptr[r] : indptr[r + 1]]
            ov = data[indptr[r] : indptr[r + 1]]
            others = nb[(ov > self.overlap) & (frames[nb] != frames[r]) & ~marked[nb]]
            cand = np.concatenate([[r], others]).astype(np.int64)
            winner = int(top_k(vd, cand, 1)[0])
            picks.append(winner)
            picked[winner] = True
            marked[cand] = True
            wn = indices[indptr[winner] : indptr[winner + 1]]
            marked[wn[data[indptr[winner] : indptr[winner + 1]] > self.overlap]] = True
        if len(picks) < k:
            rest = ids[~picked[ids]]
            picks.extend(top_k(ve, rest, k - len(picks)).tolist())
        return np.asarray(picks, dtype=np.int64)

    @staticmethod
    def _inputs(pool: PoolStats):
        views = pool.views
        if views is None:
            raise ValueError("strategy 'viewal' needs PoolStats.views, which is None")
        r = pool.num_regions
        ve = np.asarray(views.view_entropy, dtype=np.float64)
        vd = np.asarray(views.view_divergence, dtype=np.float64)
        if ve.shape != (r,) or vd.shape != (r,):
            raise ValueError(f"strategy 'viewal': view_entropy / view_divergence must have shape [{r}]")
        if not (np.all(np.isfinite(ve)) and np.all(np.isfinite(vd))):
            raise ValueError("strategy 'viewal': view_entropy / view_divergence hold NaN or infinite values")
        if views.overlap is None or getattr(views.overlap, "shape", None) != (r, r):
            raise ValueError(f"strategy 'viewal': ViewStats.overlap must be a sparse [{r}, {r}] matrix")
        ov = sp.csr_matrix(views.overlap, dtype=np.float64)
        # Coverage in either direction: max(overlap[a, b], overlap[b, a]).
        both = ov.maximum(ov.T).tocsr()
        both.sort_indices()
        return ve, vd, both
