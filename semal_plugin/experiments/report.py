"""The paper-style experiment report of a finished sweep (paper Sec. IV, Fig. 3 and Tables 1-3).

`write_report` turns the runs of `semal-plugin compare` (strategies x seeds x granularities) into:

- ``curves.png``: mean mIoU against the labelled fraction, error bars = std over seeds (Fig. 3);
  one line per strategy, one panel per granularity.
- ``reduction.json`` / ``reduction.md``: the labelled fraction at which each strategy's mean curve
  reaches Random's mean mIoU at the final budget, by linear interpolation between rounds (Table 1).
- ``reduction_spent.json`` / ``reduction_spent.md``: the same against the spent fraction (share of
  all training pixels shown to the annotator, void included; docs/departures.md#void-aware-selection)
  when the runs record it.
- ``ablation.md`` when the ablation variants ran (Table 3), ``granularity.md`` when both
  granularities ran (Table 2).

`suite_report` / `write_suite_report` make the scene suite's ``suite.json`` / ``suite.md``
(`semal-plugin suite`): per scene, the Table 1 fraction and the normalised area under the curve with
bootstrap intervals over seeds, and a summary over the held-out scenes.

Conventions: curves are aligned by round; a strategy's curve uses the rounds that all its seeds
finished. The x value of a round is the mean over seeds of its ``labelled_fraction`` (share of
labellable pixels, 0..1). The std is numpy's population std (``ddof=0``) unless asked otherwise; the
paper does not say which one it reports. Every file is written atomically.
"""

from __future__ import annotations

import functools
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from rich.table import Table

from ..atomic import atomic_write_bytes, atomic_write_json
from ..errors import InputError
from ..plugins import STRATEGY_GROUP, load_plugin
from ..strategies.base import Strategy
from ..strategies.maxmin import VARIANTS

BASELINE = "random"
# The order of the built-ins (paper Table 1 / Fig. 3): the baselines, then the max-min variants in
# their table's order; third-party strategies follow by name. Labels are the strategies' own.
ORDER = ("random", "viewal", "entropy", "coreset", *VARIANTS)
# Paper Table 3: which distance terms each variant uses (Entropy, Feature, Spatial).
ABLATION = {
    "entropy": (True, False, False),
    "coreset": (False, True, False),
    "entropy_feature": (True, True, False),
    "entropy_spatial": (True, False, True),
    "maxmin": (True, True, True),
}
ABLATION_ONLY = ("entropy_feature", "entropy_spatial")  # their presence means the ablation ran
GRANULARITY_ORDER = ("image", "superpixel")
MATCH_TOL = 1e-9  # a mean equal to the target up to float noise counts as reaching it


@dataclass
class RunResult:
    strategy: str
    seed: int
    granularity: str
    metrics: dict  # the parsed metrics.json


@dataclass
class Curve:
    """One strategy at one granularity, aggregated over seeds."""

    seeds: list[int]
    rounds: np.ndarray  # [T] round indices
    fractions: np.ndarray  # [T] mean labelled fraction
    miou: np.ndarray  # [T] mean mIoU (0..1)
    std: np.ndarray  # [T] std of mIoU over seeds


def load_results(run_dirs: list[Path]) -> list[RunResult]:
    """Read config.json + metrics.json of each run directory."""
    results = []
    for d in map(Path, run_dirs):
        config = _read_json(d / "config.json")
        metrics = _read_json(d / "metrics.json")
        for key in ("strategy", "seed", "granularity"):
            if key not in config:
                raise InputError(f"{d / 'config.json'} has no '{key}' entry")
        if not isinstance(metrics.get("rounds"), list) or not metrics["rounds"]:
            raise InputError(f"{d / 'metrics.json'} has no finished rounds")
        if any(row.get("miou") is None for row in metrics["rounds"]):
            raise InputError(f"{d / 'metrics.json'} has rounds without an mIoU (no labelled test frames): there is nothing to compare")
        results.append(RunResult(str(config["strategy"]), int(config["seed"]), str(config["granularity"]), metrics))
    return results


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path} does not exist: is this a finished run directory?") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path} is not valid JSON ({e})") from None


AXES = {
    "labelled_fraction": "Labelled fraction (of labellable pixels)",
    "spent_fraction": "Spent fraction (of all training pixels shown to the annotator, void included)",
}


def aggregate(results: list[RunResult], ddof: int = 0, axis: str = "labelled_fraction") -> dict[str, dict[str, Curve]]:
    """granularity -> strategy -> Curve (mean and std over seeds, per round); x = the rounds' `axis`."""
    groups: dict[tuple[str, str], dict[int, list[dict]]] = {}
    for r in results:
        runs = groups.setdefault((r.granularity, r.strategy), {})
        if r.seed in runs:
            raise InputError(f"two runs of strategy '{r.strategy}' at granularity '{r.granularity}' have seed {r.seed}")
        runs[r.seed] = sorted(r.metrics["rounds"], key=lambda m: m["round"])
    out: dict[str, dict[str, Curve]] = {}
    for (gran, strat), runs in groups.items():
        seeds = sorted(runs)
        n = min(len(runs[s]) for s in seeds)  # rounds every seed finished
        frac = np.array([[m[axis] for m in runs[s][:n]] for s in seeds], dtype=np.float64)
        miou = np.array([[m["miou"] for m in runs[s][:n]] for s in seeds], dtype=np.float64)
        rounds = np.array([m["round"] for m in runs[seeds[0]][:n]], dtype=np.int64)
        out.setdefault(gran, {})[strat] = Curve(seeds, rounds, frac.mean(0), miou.mean(0), miou.std(0, ddof=ddof))
    return {g: dict(sorted(out[g].items(), key=lambda kv: _strategy_key(kv[0]))) for g in _gran_sorted(out)}


def _strategy_key(name: str) -> tuple[int, str]:
    return (ORDER.index(name), "") if name in ORDER else (len(ORDER), name)


def _gran_sorted(grans) -> list[str]:
    return sorted(grans, key=lambda g: (GRANULARITY_ORDER.index(g) if g in GRANULARITY_ORDER else 99, g))


@functools.cache
def display(name: str) -> str:
    """What the report calls a strategy: its class's `label`, else its name (also when the strategy
    is not installed here: a report can be made from another machine's runs)."""
    try:
        cls = load_plugin(STRATEGY_GROUP, name, Strategy)
    except InputError:
        return name
    return cls.label or name


def fraction_to_reach(fractions: np.ndarray, miou: np.ndarray, target: float) -> float | None:
    """Labelled fraction where the piecewise-linear mean curve first reaches `target` (paper Table 1).

    Already reached at the first round: that round's fraction. Never reached: None.
    """
    hit = np.flatnonzero(miou >= target - MATCH_TOL)
    if hit.size == 0:
        return None
    i = int(hit[0])
    if i == 0:
        return float(fractions[0])
    f0, f1, m0, m1 = fractions[i - 1], fractions[i], miou[i - 1], miou[i]
    t = min(max((target - m0) / (m1 - m0), 0.0), 1.0)  # m0 < target <= m1, so m1 > m0
    return float(f0 + t * (f1 - f0))


def reduction_block(curves: dict[str, Curve], granularity: str, unit: str = "labelled") -> dict:
    """The Table 1 numbers of one granularity: every strategy against Random's final mean mIoU."""
    base = curves.get(BASELINE)
    target = float(base.miou[-1]) if base is not None else None
    target_frac = float(base.fractions[-1]) if base is not None else None
    strategies = {}
    for name, c in curves.items():
        note = None
        if base is None:
            x, note = None, f"no {display(BASELINE)} runs at granularity '{granularity}' to compare with"
        elif name == BASELINE:
            x = target_frac  # by definition: Random matches itself at its final budget
        else:
            x = fraction_to_reach(c.fractions, c.miou, target)
            if x is None:
                best = int(np.argmax(c.miou))
                note = (
                    f"{display(name)} never reaches {display(BASELINE)}'s final mIoU {_pct(target)} "
                    f"(its best is {_pct(c.miou[best])} at {_pct(c.fractions[best])} {unit})"
                )
        strategies[name] = {
            "fraction_to_match_random": x,
            "reduction": target_frac / x if x is not None and x > 0 else None,  # "more than 2x" in the paper's words
            "miou": c.miou.tolist(),
            "std": c.std.tolist(),
            "fractions": c.fractions.tolist(),
            "rounds": c.rounds.tolist(),
            "seeds": c.seeds,
            "note": note,
        }
    return {
        "granularity": granularity,
        "random_final_miou": target,
        "random_final_fraction": target_frac,
        "strategies": strategies,
    }


def write_report(results: list[RunResult], out_dir: Path, ddof: int = 0) -> dict:
    """Write curves.png, reduction.{json,md} and, when their runs exist, ablation.md and granularity.md.

    Returns the reduction dict (also reduction.json): the block of the primary granularity
    (superpixel when present, the paper's choice) at the top level, every granularity's block under
    "by_granularity".
    """
    if not results:
        raise InputError("no finished runs to report on")
    out_dir = Path(out_dir)
    curves = aggregate(results, ddof=ddof)
    primary = "superpixel" if "superpixel" in curves else next(iter(curves))
    blocks = {g: reduction_block(c, g) for g, c in curves.items()}
    reduction = {**blocks[primary], "scene": _scene_name(results), "by_granularity": blocks}

    atomic_write_bytes(out_dir / "curves.png", _curves_png(curves))
    atomic_write_json(out_dir / "reduction.json", reduction)
    atomic_write_bytes(out_dir / "reduction.md", _reduction_md(reduction).encode())
    if all("spent_fraction" in m for r in results for m in r.metrics["rounds"]):
        spent = {g: reduction_block(c, g, "spent") for g, c in aggregate(results, ddof, "spent_fraction").items()}
        spent = {**spent[primary], "scene": reduction["scene"], "by_granularity": spent, "axis": "spent_fraction"}
        atomic_write_json(out_dir / "reduction_spent.json", spent)
        atomic_write_bytes(out_dir / "reduction_spent.md", _reduction_md(spent).encode())
    if any(s in curves[primary] for s in ABLATION_ONLY):
        atomic_write_bytes(out_dir / "ablation.md", _ablation_md(curves[primary], primary).encode())
    if {"image", "superpixel"} <= set(curves):
        atomic_write_bytes(out_dir / "granularity.md", _granularity_md(curves).encode())
    return reduction


def _scene_name(results: list[RunResult]) -> str | None:
    names = {str(r.metrics.get("dataset", {}).get("name")) for r in results if r.metrics.get("dataset", {}).get("name")}
    return names.pop() if len(names) == 1 else None


def _pct(x: float) -> str:
    """A 0..1 quantity as the paper prints it: 9.28%."""
    return f"{100 * x:.2f}%"


def _ms(mean: float, std: float) -> str:
    """mIoU x100 with its std, as in paper Tables 2-3: 93.12 (0.64)."""
    return f"{100 * mean:.2f} ({100 * std:.2f})"


def _curves_png(curves: dict[str, dict[str, Curve]]) -> bytes:
    fig = Figure(figsize=(5.0 * len(curves), 4.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(curves), squeeze=False)[0]
    # One colour per strategy across all panels.
    colour = {s: f"C{i % 10}" for i, s in enumerate(sorted({s for c in curves.values() for s in c}, key=_strategy_key))}
    for ax, (gran, by_strat) in zip(axes, curves.items()):
        for name, c in by_strat.items():
            ax.errorbar(100 * c.fractions, 100 * c.miou, yerr=100 * c.std, marker="o", ms=4, capsize=3,
                        color=colour[name], label=f"{display(name)} (n={len(c.seeds)})")
        if BASELINE in by_strat:  # the level Table 1 asks every strategy to reach
            ax.axhline(100 * by_strat[BASELINE].miou[-1], color=colour[BASELINE], ls=":", lw=1)
        ax.set_xlabel("labelled pixels (%)")
        ax.set_ylabel("mIoU (%)")
        ax.set_title(f"{gran} selection")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _reduction_md(reduction: dict) -> str:
    scene = f" on {reduction['scene']}" if reduction.get("scene") else ""
    lines = [f"# Annotation needed to match {display(BASELINE)}{scene} (paper Table 1)", ""]
    lines.append(
        f"{AXES[reduction.get('axis', 'labelled_fraction')]} at which a strategy's mean mIoU curve over seeds "
        f"first reaches {display(BASELINE)}'s mean mIoU at the final budget, by linear interpolation "
        "between rounds."
    )
    for gran, block in reduction["by_granularity"].items():
        lines += ["", f"## {gran.capitalize()} selection", ""]
        if block["random_final_miou"] is not None:
            lines += [
                f"Target: {display(BASELINE)} reaches {_pct(block['random_final_miou'])} mIoU at "
                f"{_pct(block['random_final_fraction'])} {'spent' if reduction.get('axis') == 'spent_fraction' else 'labelled'}.",
                "",
            ]
        lines += ["| Method | Labels to match Random | Reduction | Seeds |", "|---|---:|---:|---:|"]
        notes = []
        for name, s in block["strategies"].items():
            x = s["fraction_to_match_random"]
            if x is None:
                notes.append(s["note"])
                cell, red = f"never [{len(notes)}]", "–"
            else:
                cell, red = _pct(x), "–" if s["reduction"] is None else f"{s['reduction']:.2f}×"
            lines.append(f"| {display(name)} | {cell} | {red} | {len(s['seeds'])} |")
        if notes:
            lines.append("")
            lines += [f"[{i}] {n}." for i, n in enumerate(notes, 1)]
    return "\n".join(lines) + "\n"


def _bold_best(cells: list[list[tuple[float, str] | None]]) -> list[list[str]]:
    """Bold the best mean per column, as the paper does; None cells print as a dash."""
    out = [["–" if c is None else c[1] for c in row] for row in cells]
    for j in range(len(cells[0]) if cells else 0):
        col = [(row[j][0], i) for i, row in enumerate(cells) if row[j] is not None]
        if len(col) > 1:
            best = max(m for m, _ in col)
            for m, i in col:
                if m == best:
                    out[i][j] = f"**{out[i][j]}**"
    return out


def _ablation_md(curves: dict[str, Curve], granularity: str) -> str:
    n_rounds = max(len(c.rounds) for c in curves.values())
    batches = list(range(1, n_rounds))  # batch 0 is the shared random start (paper Table 3)
    names = list(ABLATION)
    cells = [
        [(curves[s].miou[b], _ms(curves[s].miou[b], curves[s].std[b])) if s in curves and b < len(curves[s].miou) else None
         for b in batches]
        for s in names
    ]
    body = _bold_best(cells)
    lines = [
        f"# Ablation of the distance terms ({granularity} selection, paper Table 3)",
        "",
        "mIoU x100, mean (std) over seeds; Feature alone is CoreSet, all three terms are MaxMin.",
        "",
        "| Entropy | Feature | Spatial | Strategy | " + " | ".join(f"Batch {b}" for b in batches) + " |",
        "|:-:|:-:|:-:|---|" + "---:|" * len(batches),
    ]
    for s, row in zip(names, body):
        marks = " | ".join("✓" if on else "" for on in ABLATION[s])
        lines.append(f"| {marks} | {display(s)} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def _granularity_md(curves: dict[str, dict[str, Curve]]) -> str:
    both = [s for s in curves["superpixel"] if s in curves["image"]]
    n_rounds = max(len(curves[g][s].rounds) for g in ("image", "superpixel") for s in both) if both else 0
    lines = [
        "# Effect of selection granularity (paper Table 2)",
        "",
        "mIoU x100, mean (std) over seeds.",
        "",
        "| Method | " + " | ".join(f"Batch {b}" for b in range(n_rounds)) + " |",
        "|---|" + "---:|" * n_rounds,
    ]
    for s in sorted(both, key=_strategy_key):
        lines.append(f"| **{display(s)}** |" + " |" * n_rounds)
        rows = [curves[g][s] for g in ("image", "superpixel")]
        cells = [[(c.miou[b], _ms(c.miou[b], c.std[b])) if b < len(c.miou) else None for b in range(n_rounds)] for c in rows]
        for label, row in zip(("Image", "Superpixel"), _bold_best(cells)):
            lines.append(f"| {label} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def rich_table(reduction: dict) -> Table:
    """The terminal summary: per granularity and strategy, mean (std) mIoU per round and Table 1's fraction."""
    blocks = reduction["by_granularity"]
    n_rounds = max(len(s["miou"]) for b in blocks.values() for s in b["strategies"].values())
    table = Table(title="Active learning results (mIoU x100, mean (std) over seeds)")
    if len(blocks) > 1:
        table.add_column("Granularity")
    table.add_column("Strategy")
    table.add_column("Seeds", justify="right")
    for k in range(n_rounds):
        table.add_column(f"Round {k}", justify="right")
    table.add_column("Labels to match Random", justify="right")
    table.add_column("Reduction", justify="right")
    for gran, block in blocks.items():
        for name, s in block["strategies"].items():
            per_round = [_ms(m, sd) for m, sd in zip(s["miou"], s["std"])]
            per_round += ["–"] * (n_rounds - len(per_round))
            x = s["fraction_to_match_random"]
            row = [display(name), str(len(s["seeds"])), *per_round,
                   _pct(x) if x is not None else "never",
                   "–" if s["reduction"] is None else f"{s['reduction']:.2f}×"]
            table.add_row(*([gran] if len(blocks) > 1 else []), *row)
    return table
