"""The scale of max-min's normalised terms: backs docs/results.md#built-in-room (with the paper's
normalisation the entropy term dominates d').

Usage: .venv/bin/python docs/results/tools/maxmin_term_scales.py RUN_DIR (a maxmin run of a sweep).

On the run's round-0 field: the 10/50/90% quantiles of u over the unlabelled regions, and of the
nearest-labelled distances d_f, d_s that D(x) = min_y d'(x, y) sees when round 1 starts. One JSON line.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from semal_plugin.loop.rundir import open_run
from semal_plugin.loop.scoring import score_pool
from semal_plugin.strategies.maxmin import maxmin_terms


def nearest(x: np.ndarray, labelled: np.ndarray) -> np.ndarray:
    """Each unlabelled row's distance to its nearest labelled row."""
    a, b = x[~labelled], x[labelled]
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    return np.sqrt(np.maximum(d2, 0)).min(1)


def quantiles(v: np.ndarray) -> list[float]:
    return [round(float(x), 3) for x in np.quantile(v, [0.1, 0.5, 0.9])]


def term_scales(run_dir: Path) -> dict:
    r = open_run(run_dir, device="cpu")
    labelled = r.pool_round_of == 0
    stats = score_pool(r.field(0), r.scene, r.regions, labelled, frozenset({"entropy", "features", "centroids"}))
    u, (f, s) = maxmin_terms(stats, True, True, True, "maxmin")
    return {"u_unlabelled_q10_50_90": quantiles(u[~labelled]), "d_f_to_nearest_labelled": quantiles(nearest(f, labelled)),
            "d_s_to_nearest_labelled": quantiles(nearest(s, labelled))}


def main(argv: list[str]) -> None:
    if len(argv) != 1:
        sys.exit(__doc__)
    print(json.dumps(term_scales(Path(argv[0]))))


if __name__ == "__main__":
    main(sys.argv[1:])
