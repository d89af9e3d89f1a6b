"""The expected void share of regions nobody has labelled yet, for `--void-aware` (ours, not the
paper's; docs/departures.md#void-aware-selection).

On a real capture the field is most uncertain where nothing is ever labelled (unannotated surfaces,
holes in the sensor depth), so entropy-driven strategies spend their budget on regions the oracle
returns as void. Void is spatially coherent, and the labelled pool reveals it: every labelled region
comes back with its void share. A region's expected void share is the mean void share of the
VOID_NEIGHBOURS labelled regions whose centroids lie nearest to its own, and `--void-aware` scores
entropy times (1 - that share): the expected uncertainty of the pixels that will get a label.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

VOID_NEIGHBOURS = 8


def void_estimate(centroids: np.ndarray, labelled: np.ndarray, void_share: np.ndarray, k: int = VOID_NEIGHBOURS) -> np.ndarray:
    """[R] void share: known for labelled regions, the mean of the k nearest labelled regions (by
    centroid) elsewhere; the labelled mean for a region without a centroid; 0 with nothing labelled."""
    labelled = np.asarray(labelled, bool)
    known = labelled & np.isfinite(void_share)
    out = np.zeros(len(labelled))
    if not known.any():
        return out
    out[~known] = float(void_share[known].mean())  # the fallback: no centroid, or no labelled one
    out[known] = void_share[known]
    centroids = np.asarray(centroids, dtype=np.float64)
    located = np.isfinite(centroids).all(1)
    anchors, targets = known & located, ~known & located
    if anchors.any() and targets.any():
        kk = min(k, int(anchors.sum()))
        _, nn = cKDTree(centroids[anchors]).query(centroids[targets], k=kk)
        out[targets] = void_share[anchors][np.asarray(nn).reshape(int(targets.sum()), kk)].mean(1)
    return out
