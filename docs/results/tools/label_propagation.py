"""Label propagation of a sweep (docs/results.md#label-propagation): for every run and round, the
exported labels (`semal-plugin export labels`, given labels winning over the field's argmax)
against the scene's ground truth, on the training frames' unlabelled pixels, on all training
pixels and on the test frames. One JSON line per run and round on stdout; with --table, a
Markdown table instead: mean (std) over the seeds per strategy and round.

usage: python label_propagation.py SWEEP_DIR [STRATEGY ...] [--table]   (SWEEP_DIR/runs/<granularity>-<strategy>-seed<s>/)
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from semal_plugin.tools.export_labels import export_labels

PARTS = ("train_unlabelled", "train", "test")


def rows(sweep: Path, strategies: list[str]):
    for run in sorted((sweep / "runs").iterdir()):
        m = re.fullmatch(r"(\w+?)-(\w+)-seed(\d+)", run.name)
        if not m or (strategies and m.group(2) not in strategies):
            continue
        for row in json.loads((run / "metrics.json").read_text())["rounds"]:
            with tempfile.TemporaryDirectory() as tmp:
                _, legend = export_labels(run, round=row["round"], out_dir=Path(tmp) / "labels", fuse=False, device="cpu", progress=False)
            agree = legend["agreement_with_scene_labels"]
            yield {"strategy": m.group(2), "seed": int(m.group(3)), "round": row["round"], "labelled_fraction": row["labelled_fraction"],
                   "field_test_miou": row["miou"], **{f"{p}_{k}": agree[p][k] for p in PARTS for k in ("accuracy", "miou")}}


def table(found: list[dict]) -> str:
    """Mean (std over seeds) x100 per strategy and round."""
    groups = defaultdict(list)
    for r in found:
        groups[r["strategy"], r["round"]].append(r)
    cols = ["labelled_fraction", "train_unlabelled_accuracy", "train_unlabelled_miou", "test_accuracy", "test_miou", "field_test_miou"]
    out = ["| strategy | round | seeds | " + " | ".join(cols) + " |", "|---|---:|---:|" + "---:|" * len(cols)]
    for (strategy, k), rs in sorted(groups.items()):
        cells = [f"{100 * np.mean([r[c] for r in rs]):.2f} ({100 * np.std([r[c] for r in rs]):.2f})" for c in cols]
        out.append(f"| {strategy} | {k} | {len(rs)} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str]) -> None:
    as_table = "--table" in argv
    args = [a for a in argv if a != "--table"]
    sweep, strategies = Path(args[0]), args[1:]
    if as_table:
        print(table(list(rows(sweep, strategies))))
        return
    for r in rows(sweep, strategies):
        print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
