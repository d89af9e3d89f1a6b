"""Usage: .venv/bin/python scripts/analyse_selection.py SWEEP_DIR (a `semal-plugin compare` output).

What each strategy chose in a sweep (rounds >= 1, mean over seeds): the share of chosen pixels that
belong to rare classes (< 0.2% of the training pixels), the mean majority-class purity of the chosen
regions, and how many rare classes the final pool labels at all."""
import json, sys
from pathlib import Path
import numpy as np
from semal_plugin.loop.rundir import open_run
root = Path(sys.argv[1])
rows = {}
for d in sorted((root / "runs").iterdir()):
    r = open_run(d, device="cpu")
    lab = r.scene.labels[r.scene.train_ids]  # [n, H, W]
    maps = r.regions.maps
    C = r.scene.num_classes
    share = np.bincount(lab[lab >= 0].ravel(), minlength=C) / (lab >= 0).sum()
    rare = share < 0.002
    sel = np.flatnonzero(r.pool_round_of >= 1)  # regions chosen by the strategy (rounds >= 1)
    m = np.isin(maps, sel)
    chosen = lab[m]
    chosen = chosen[chosen >= 0]
    # region purity: share of the region's majority class
    flat_r, flat_l = maps.ravel(), lab.ravel()
    ok = flat_l >= 0
    cnt = np.zeros((r.regions.num_regions, C)); np.add.at(cnt, (flat_r[ok], flat_l[ok]), 1)
    purity = cnt.max(1) / np.maximum(cnt.sum(1), 1)
    all_lab = np.flatnonzero(r.pool_round_of >= 0)
    seen = (cnt[all_lab] > 0).any(0)
    name = d.name.split("-")[1]
    rows.setdefault(name, []).append([np.isin(chosen, np.flatnonzero(rare)).mean(), purity[sel].mean(), seen[rare].sum(), rare.sum()])
for name, v in rows.items():
    v = np.array(v, float)
    print(json.dumps({"strategy": name, "rare_pixel_share": round(v[:, 0].mean(), 4), "mean_purity": round(v[:, 1].mean(), 3),
                      "rare_classes_labelled": f"{v[:, 2].mean():.1f}/{int(v[0, 3])}"}))
