"""2r against the true diameter in `maxmin`'s normalisation: backs docs/results.md#maxmin-normalisation.

Usage: .venv/bin/python docs/results/tools/maxmin_diameter.py RUN_DIR... (maxmin runs of a sweep).

`maxmin` divides d_f and d_s by 2r (r: the largest distance of a region to the pool's mean), an
upper bound of the pool's diameter (strategies/maxmin.py). This measures what that choice changes
against the true diameter on each run's round-0 field: the diameter / 2r ratio of each block, and
how many of round 1's picks differ. It first checks that the 2r picks are the run's own
(`picks_are_the_runs`). One JSON line per run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from semal_plugin.loop.controller import budget
from semal_plugin.loop.rundir import open_run
from semal_plugin.loop.scoring import score_pool
from semal_plugin.strategies.maxmin import MaxMinStrategy, maxmin_terms


def diameter(x: np.ndarray) -> float:
    """The largest pairwise distance, exactly: a pair can beat a lower bound L only if both points
    lie farther than L - r from the mean (r their largest distance to it), so only those are paired."""
    x = x - x.mean(0)
    rad = np.linalg.norm(x, axis=1)
    a = int(np.argmax(np.linalg.norm(x - x[int(np.argmax(rad))], axis=1)))
    lower = float(np.linalg.norm(x - x[a], axis=1).max())  # a double sweep's pair: a lower bound
    c = x[rad > lower - rad.max()]
    best = lower
    for i in range(0, len(c), 2048):
        b = c[i : i + 2048]
        d2 = (b * b).sum(1)[:, None] + (c * c).sum(1)[None] - 2.0 * b @ c.T
        best = max(best, float(np.sqrt(max(d2.max(), 0.0))))
    return best


def diameter_figures(run_dir: Path) -> dict:
    r = open_run(run_dir, device="cpu")
    cfg = r.config
    labelled = r.pool_round_of == 0
    strategy = MaxMinStrategy()
    # As the loop scores round 0 (semal_plugin.loop.controller.Loop.select, seed + 0).
    stats = score_pool(r.field(0), r.scene, r.regions, labelled, strategy.needs, cfg.pixels_per_region, seed=cfg.seed)
    k = budget(cfg.round_fraction, r.regions.num_regions)
    ours = strategy.select(stats, k, np.random.default_rng([cfg.seed, 0]))
    u, _ = maxmin_terms(stats, True, True, True, "maxmin")
    raw = [np.asarray(stats.features, np.float64), np.asarray(stats.centroids, np.float64)]
    diam = [diameter(b) for b in raw]
    two_r = [2.0 * np.linalg.norm(b - b.mean(0), axis=1).max() for b in raw]
    exact_blocks = [(b - b.mean(0)) / d for b, d in zip(raw, diam)]
    exact = strategy.select_terms(stats, k, np.random.default_rng([cfg.seed, 0]), u, exact_blocks)
    return {
        "run": Path(run_dir).name,
        "regions": int(r.regions.num_regions), "k": int(k),
        "picks_are_the_runs": bool(np.array_equal(np.sort(ours), np.sort(r.selected(0)))),
        "diameter_over_2r_features": round(diam[0] / two_r[0], 4),
        "diameter_over_2r_spatial": round(diam[1] / two_r[1], 4),
        "picks_changed_by_the_true_diameter": round(1.0 - len(np.intersect1d(ours, exact)) / k, 4),
    }


def main(argv: list[str]) -> None:
    if not argv:
        sys.exit(__doc__)
    for path in argv:
        print(json.dumps(diameter_figures(Path(path))))


if __name__ == "__main__":
    main(sys.argv[1:])
