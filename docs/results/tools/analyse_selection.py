"""What each strategy of a sweep chose: backs docs/results.md#built-in-room (class purity and rare
classes of the chosen regions).

Usage: .venv/bin/python docs/results/tools/analyse_selection.py SWEEP_DIR (a `semal-plugin compare`
output: SWEEP_DIR/runs/<granularity>-<strategy>-seed<seed>/).

One JSON line per strategy, means over its seeds, of the regions chosen in rounds >= 1: the share of
chosen pixels that belong to rare classes (< 0.2% of the training pixels), the mean majority-class
purity of the chosen regions, and how many rare classes the final pool labels at all.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from semal_plugin.loop.rundir import open_run

RARE = 0.002  # a class is rare below this share of the labelled training pixels


def selection_figures(run_dir: Path) -> list[float]:
    """[rare pixel share, mean purity, rare classes labelled, rare classes] of one run."""
    r = open_run(run_dir, device="cpu")
    lab = r.scene.labels[r.scene.train_ids]  # [n, H, W]
    maps = r.regions.maps
    C = r.scene.num_classes
    share = np.bincount(lab[lab >= 0].ravel(), minlength=C) / (lab >= 0).sum()
    rare = share < RARE
    sel = np.flatnonzero(r.pool_round_of >= 1)  # regions chosen by the strategy (rounds >= 1)
    chosen = lab[np.isin(maps, sel)]
    chosen = chosen[chosen >= 0]
    # region purity: the share of the region's labelled pixels in its majority class
    flat_r, flat_l = maps.ravel(), lab.ravel()
    ok = flat_l >= 0
    cnt = np.zeros((r.regions.num_regions, C))
    np.add.at(cnt, (flat_r[ok], flat_l[ok]), 1)
    purity = cnt.max(1) / np.maximum(cnt.sum(1), 1)
    seen = (cnt[np.flatnonzero(r.pool_round_of >= 0)] > 0).any(0)
    return [float(np.isin(chosen, np.flatnonzero(rare)).mean()), float(purity[sel].mean()), float(seen[rare].sum()), float(rare.sum())]


def main(argv: list[str]) -> None:
    if len(argv) != 1:
        sys.exit(__doc__)
    rows: dict[str, list] = {}
    for d in sorted((Path(argv[0]) / "runs").iterdir()):
        rows.setdefault(d.name.split("-")[1], []).append(selection_figures(d))
    for name, v in rows.items():
        v = np.array(v, float)
        print(json.dumps({"strategy": name, "rare_pixel_share": round(v[:, 0].mean(), 4), "mean_purity": round(v[:, 1].mean(), 3),
                          "rare_classes_labelled": f"{v[:, 2].mean():.1f}/{int(v[0, 3])}"}))


if __name__ == "__main__":
    main(sys.argv[1:])
