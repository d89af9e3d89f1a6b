"""Label propagation of a sweep (docs/results.md#label-propagation): for every run and round, the
exported labels (`semal-plugin export labels`, given labels winning over the field's argmax)
against the scene's ground truth, on the training frames' unlabelled pixels, on all training
pixels and on the test frames. One JSON line per run and round on stdout, round by round
(every run's round k before any run's next round; --rounds picks and orders them, --seeds picks
the runs' seeds); with --table,
a Markdown table instead: mean (std) over the seeds per strategy and round.

usage: python label_propagation.py SWEEP_DIR [STRATEGY ...] [--seeds S ...] [--rounds K ...] [--table]   (SWEEP_DIR/runs/<granularity>-<strategy>-seed<s>/)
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


def rows(sweep: Path, strategies: list[str], rounds: list[int] | None = None, seeds: list[int] | None = None):
    runs = []
    for run in sorted((sweep / "runs").iterdir()):
        m = re.fullmatch(r"(\w+?)-(\w+)-seed(\d+)", run.name)
        if m and (not strategies or m.group(2) in strategies) and (seeds is None or int(m.group(3)) in seeds):
            runs.append((run, m, {r["round"]: r for r in json.loads((run / "metrics.json").read_text())["rounds"]}))
    every = sorted({k for *_, metrics in runs for k in metrics})
    for k in every if rounds is None else rounds:
        for run, m, metrics in runs:
            if k not in metrics:
                continue
            row = metrics[k]
            with tempfile.TemporaryDirectory() as tmp:
                _, legend = export_labels(run, round=row["round"], out_dir=Path(tmp) / "labels", fuse=False, device="cpu", progress=False)
            agree = legend["agreement_with_scene_labels"]
            yield {"strategy": m.group(2), "seed": int(m.group(3)), "round": row["round"], "labelled_fraction": row["labelled_fraction"],
                   "field_test_miou": row["miou"], **{f"{p}_{metric}": agree[p][metric] for p in PARTS for metric in ("accuracy", "miou")}}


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
    lists = {}
    for flag in ("--rounds", "--seeds"):  # each takes the integers that follow it
        if flag in args:
            i = args.index(flag)
            j = next((n for n in range(i + 1, len(args)) if args[n].startswith("--")), len(args))
            lists[flag], args = [int(a) for a in args[i + 1:j]], args[:i] + args[j:]
    sweep, strategies = Path(args[0]), args[1:]
    found = rows(sweep, strategies, lists.get("--rounds"), lists.get("--seeds"))
    if as_table:
        print(table(list(found)))
        return
    for r in found:
        print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
