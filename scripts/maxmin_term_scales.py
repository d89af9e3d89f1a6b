"""Usage: .venv/bin/python scripts/maxmin_term_scales.py RUN_DIR (a maxmin run of a sweep).

Scale of max-min's normalised terms on a sweep run's round-0 field: u over the pool, and the
nearest-labelled distances d_f, d_s that D(x) = min_y d'(x, y) sees when round 1 starts."""
import json, sys
from pathlib import Path
import numpy as np
from semal_plugin.loop.rundir import open_run
from semal_plugin.loop.scoring import score_pool
from semal_plugin.strategies.maxmin import maxmin_terms
r = open_run(Path(sys.argv[1]), device="cpu")
labelled = r.pool_round_of == 0
stats = score_pool(r.field(0), r.scene, r.regions, labelled, frozenset({"entropy", "features", "centroids"}))
u, (f, s) = maxmin_terms(stats, True, True, True, "maxmin")
def nn(x):
    a, b = x[~labelled], x[labelled]
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    return np.sqrt(np.maximum(d2, 0)).min(1)
q = lambda v: [round(float(x), 3) for x in np.quantile(v, [0.1, 0.5, 0.9])]
print(json.dumps({"u_unlabelled_q10_50_90": q(u[~labelled]), "d_f_to_nearest_labelled": q(nn(f)), "d_s_to_nearest_labelled": q(nn(s))}))
