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


# --- The scene suite's statistics (`semal-plugin suite`, docs/results.md#the-scene-suite) ---------
# Per seed curves, the area under the mIoU-vs-labels curve and a bootstrap over seeds; the point
# estimates are the ones above (Table 1's fraction on the mean curve), the intervals resample seeds.

BASELINES = ("random", "entropy", "coreset", "viewal", "maxmin")  # the paper's Table 1 rows (Sec. IV-A)
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0  # the resamples are fixed: a report is the same every time it is written
LEVEL = 0.95


@dataclass
class SeedCurves:
    """One strategy at one granularity, seed by seed (rows in `seeds` order), on the rounds that
    every seed finished (aggregate's convention)."""

    seeds: list[int]
    fractions: np.ndarray  # [S, T] labelled fraction of each seed's round
    miou: np.ndarray  # [S, T]


def seed_curves(results: list[RunResult], granularity: str, strategy: str, axis: str = "labelled_fraction") -> SeedCurves | None:
    """The runs of `strategy` at `granularity` as per-seed curves; None when there are none."""
    runs = {r.seed: sorted(r.metrics["rounds"], key=lambda m: m["round"])
            for r in results if r.strategy == strategy and r.granularity == granularity}
    if not runs:
        return None
    seeds = sorted(runs)
    n = min(len(runs[s]) for s in seeds)
    frac = np.array([[m[axis] for m in runs[s][:n]] for s in seeds], dtype=np.float64)
    miou = np.array([[m["miou"] for m in runs[s][:n]] for s in seeds], dtype=np.float64)
    return SeedCurves(seeds, frac, miou)


def area_under_curve(fractions: np.ndarray, miou: np.ndarray) -> np.ndarray:
    """The trapezoid area under mIoU against the labelled fraction over the rounds (last axis),
    divided by the fraction's range: a mean mIoU over the budget, the usual summary of a learning
    curve in the active-learning literature. One round (no range): that round's mIoU."""
    fractions, miou = np.asarray(fractions, np.float64), np.asarray(miou, np.float64)
    if fractions.shape[-1] == 1:
        return miou[..., 0]
    dx = np.diff(fractions, axis=-1)
    area = (dx * (miou[..., 1:] + miou[..., :-1]) / 2).sum(-1)
    return area / (fractions[..., -1] - fractions[..., 0])


def first_reach(fractions: np.ndarray, miou: np.ndarray, target: np.ndarray) -> np.ndarray:
    """`fraction_to_reach` row by row ([B, T] curves, [B] targets), +inf where a row never reaches."""
    hit = miou >= np.asarray(target)[:, None] - MATCH_TOL
    reached = hit.any(1)
    i = np.argmax(hit, 1)
    rows = np.arange(len(i))
    prev = np.maximum(i - 1, 0)
    f0, f1, m0, m1 = fractions[rows, prev], fractions[rows, i], miou[rows, prev], miou[rows, i]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((target - m0) / (m1 - m0), 0.0, 1.0)
    x = np.where(i == 0, fractions[:, 0], f0 + np.nan_to_num(t) * (f1 - f0))
    return np.where(reached, x, np.inf)


def bootstrap_indices(n: int, resamples: int = BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED) -> np.ndarray:
    """[resamples, n] seed indices drawn with replacement by a fixed generator."""
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def interval(samples: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """The percentile interval of bootstrap samples (+inf allowed): each bound is one of the
    samples (numpy's inverted_cdf), so an infinite sample never turns a bound into nan."""
    a = (1 - level) / 2
    lo, hi = np.quantile(np.asarray(samples, np.float64), [a, 1 - a], method="inverted_cdf")
    return float(lo), float(hi)


def distinct_resamples(n: int) -> int:
    """How many different multisets of n seeds a bootstrap can draw: C(2n - 1, n) (10 for 3 seeds)."""
    from math import comb

    return comb(2 * n - 1, n)


def labels_to_match_samples(base: SeedCurves, other: SeedCurves, idx_base: np.ndarray, idx_other: np.ndarray) -> np.ndarray:
    """Table 1's quantity on each resample: Random's final mean mIoU over its resampled seeds is the
    target, and the fraction where `other`'s mean curve over its resampled seeds first reaches it
    (+inf: never). Random against itself gives its final mean fraction."""
    bm, bf = base.miou[idx_base].mean(1), base.fractions[idx_base].mean(1)  # [B, T]
    if other is base:
        return bf[:, -1]
    om, of = other.miou[idx_other].mean(1), other.fractions[idx_other].mean(1)
    return first_reach(of, om, bm[:, -1])


def _finite(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def suite_scene_block(results: list[RunResult], resamples: int = BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED) -> dict:
    """One scene of the suite at its primary granularity (superpixel where it ran): per strategy,
    Table 1's labels to match Random (reduction_block's point estimate) with a percentile bootstrap
    interval over seeds, and the normalised area under the curve (per seed, then the mean) with
    the same bootstrap. Seeds are resampled jointly for Random and a strategy run on the same
    seeds (runs of one seed share the round-0 pool), else independently. In the result, null in a
    labels field means never (within the budget)."""
    curves = aggregate(results)
    primary = "superpixel" if "superpixel" in curves else next(iter(curves))
    block = reduction_block(curves[primary], primary)
    base = seed_curves(results, primary, BASELINE)
    idx_base = bootstrap_indices(len(base.seeds), resamples, seed) if base is not None else None
    strategies = {}
    for name, row in block["strategies"].items():
        sc = seed_curves(results, primary, name)
        paired = base is not None and sc.seeds == base.seeds
        idx = idx_base if paired else bootstrap_indices(len(sc.seeds), resamples, (seed, 1))
        aucs = area_under_curve(sc.fractions, sc.miou)
        auc_lo, auc_hi = interval(aucs[idx].mean(1))
        entry = {
            "labels_to_match_random": row["fraction_to_match_random"],
            "labels_interval": None,
            "never_share": None,
            "reduction": row["reduction"],
            "note": row["note"],
            "auc": float(aucs.mean()),
            "auc_interval": [auc_lo, auc_hi],
            "auc_per_seed": aucs.tolist(),
            "final_miou": row["miou"][-1],
            "seeds": sc.seeds,
            "paired_with_random": paired,
        }
        if base is not None:
            samples = labels_to_match_samples(base, base if name == BASELINE else sc, idx_base, idx)
            lo, hi = interval(samples)
            entry["labels_interval"] = [_finite(lo), _finite(hi)]
            entry["never_share"] = float(np.mean(~np.isfinite(samples)))
        strategies[name] = entry
    return {
        "granularity": primary,
        "granularities": list(curves),
        "random_final_miou": block["random_final_miou"],
        "random_final_fraction": block["random_final_fraction"],
        "strategies": strategies,
    }


def _inf(x: float | None) -> float:
    return np.inf if x is None else x


def suite_summary(scenes: dict[str, dict], held_out: list[str]) -> dict:
    """Per strategy across the held-out scenes only: on how many it ran, on how many its labels to
    match Random lie within the 95% interval of the scene's best strategy (its point estimate at or
    below the best's upper bound; never counts as +inf) and its AUC within the best's interval (at
    or above the best's lower bound), and its worst ratio of labels to the scene's best baseline
    (BASELINES: the fewest labels among those that ran) and worst AUC difference to the best
    baseline's AUC, with the scene where each is worst."""
    names = sorted({s for n in held_out for s in scenes[n]["strategies"]}, key=_strategy_key)
    out = {}
    for name in names:
        row = {"scenes": 0, "labels_within_best": 0, "labels_compared": 0, "auc_within_best": 0,
               "worst_ratio_to_best_baseline": None, "worst_ratio_scene": None, "worst_ratio_never": False,
               "worst_auc_gap_to_best_baseline": None, "worst_auc_gap_scene": None}
        worst_ratio, worst_gap = -np.inf, np.inf
        for scene in held_out:
            s = scenes[scene]["strategies"]
            if name not in s:
                continue
            row["scenes"] += 1
            best_auc = max(s, key=lambda k: s[k]["auc"])
            row["auc_within_best"] += s[name]["auc"] >= s[best_auc]["auc_interval"][0]
            base_aucs = [s[b]["auc"] for b in BASELINES if b in s]
            if base_aucs and s[name]["auc"] - max(base_aucs) < worst_gap:
                worst_gap, row["worst_auc_gap_scene"] = s[name]["auc"] - max(base_aucs), scene
            if scenes[scene]["random_final_miou"] is None:
                continue
            row["labels_compared"] += 1
            best = min(s, key=lambda k: _inf(s[k]["labels_to_match_random"]))
            row["labels_within_best"] += _inf(s[name]["labels_to_match_random"]) <= _inf(s[best]["labels_interval"][1])
            best_base = min(_inf(s[b]["labels_to_match_random"]) for b in BASELINES if b in s)
            ratio = _inf(s[name]["labels_to_match_random"]) / best_base
            if ratio > worst_ratio:
                worst_ratio, row["worst_ratio_scene"] = ratio, scene
        if row["worst_ratio_scene"] is not None:
            row["worst_ratio_never"] = not np.isfinite(worst_ratio)
            row["worst_ratio_to_best_baseline"] = _finite(worst_ratio)
        if row["worst_auc_gap_scene"] is not None:
            row["worst_auc_gap_to_best_baseline"] = float(worst_gap)
        out[name] = row
    return out


ROLES = {"development": "development (in-sample)", "held_out": "held out"}


def suite_report(scenes: list[dict], resamples: int = BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED) -> dict:
    """The suite's report from its finished scenes, in the suite's order: each a dict with "name",
    "spec", "role" ("development" or "held_out") and "results" (its RunResults); scenes without
    results are listed as pending."""
    done = [s for s in scenes if s.get("results")]
    blocks = {}
    for s in done:
        blocks[s["name"]] = {"spec": s["spec"], "role": s["role"], "dataset": _scene_name(s["results"]),
                             **suite_scene_block(s["results"], resamples, seed)}
    held_out = [n for n, b in blocks.items() if b["role"] == "held_out"]
    seed_counts = sorted({len(e["seeds"]) for b in blocks.values() for e in b["strategies"].values()})
    return {
        "scenes": blocks,
        "development": [s["name"] for s in scenes if s["role"] == "development"],
        "held_out": held_out,
        "pending": [s["name"] for s in scenes if not s.get("results")],
        "summary": suite_summary(blocks, held_out),
        "bootstrap": {"resamples": resamples, "rng_seed": seed, "level": LEVEL, "method": "percentile, numpy's inverted_cdf",
                      "distinct_resamples": {str(n): distinct_resamples(n) for n in seed_counts}},
    }


def write_suite_report(report: dict, out_dir: Path) -> None:
    """suite.json (the report dict) and suite.md in out_dir, atomically."""
    atomic_write_json(Path(out_dir) / "suite.json", report)
    atomic_write_bytes(Path(out_dir) / "suite.md", suite_md(report).encode())


def _bound(x: float | None) -> str:
    return "never" if x is None else _pct(x)


def _labels_cell(e: dict) -> tuple[str, str]:
    x, iv = e["labels_to_match_random"], e["labels_interval"]
    return ("never" if x is None else _pct(x)), ("–" if iv is None else f"[{_bound(iv[0])}, {_bound(iv[1])}]")


def suite_md(report: dict) -> str:
    boot = report["bootstrap"]
    counts = ", ".join(f"{v} for {k} seed{'' if k == '1' else 's'}" for k, v in boot["distinct_resamples"].items())
    lines = [
        f"# Scene suite: labels to match {display(BASELINE)} and the area under the curve",
        "",
        "Each scene's sweep is an ordinary `compare` output in the scene's folder (its reduction.md, curves.png "
        "and runs/). **Labels to match Random**: the labelled fraction (share of labellable pixels) at which a "
        "strategy's mean mIoU curve over seeds first reaches Random's mean mIoU at the final budget, by linear "
        "interpolation between rounds (paper Table 1, as in reduction.md). **AUC**: the area under mIoU against "
        "the labelled fraction (trapezoid over the rounds) divided by the fraction's range, i.e. a mean mIoU over "
        "the budget (x100), per seed and then the mean over seeds.",
        "",
        f"**Intervals**: {round(100 * boot['level'])}% percentile bootstrap over seeds, {boot['resamples']:,} "
        f"resamples of the seeds with replacement from a fixed generator (seed {boot['rng_seed']}); every resample "
        "recomputes Random's target and the strategy's fraction (jointly resampled where the strategy ran on "
        "Random's seeds, which share the round-0 pool). A resample that never reaches Random's final mIoU within "
        "the budget counts as +inf: an upper bound \"never\" means at least 2.5% of the resamples never reach it, "
        "a lower bound \"never\" at least 97.5%. "
        f"A bootstrap over few seeds has few distinct resamples ({distinct_resamples(3)} for 3 seeds; here {counts}), "
        "so its interval is coarse: with 3 seeds the 95% interval of a mean runs from the all-worst-seed resample "
        "to the all-best-seed one (each drawn with probability 1/27), i.e. the range of the seeds' values.",
        "",
        "**Development (in-sample)**: a scene on which the strategies' settings were chosen (`--development`); "
        "its figures are in-sample. **Held out**: every other scene; the summary counts held-out scenes only.",
        "",
    ]
    held = report["held_out"]
    lines += [f"## Summary over the held-out scenes ({', '.join(held) if held else 'none'})", ""]
    if not held:
        lines += ["No held-out scene has finished: every finished scene is a development scene, so there is no "
                  "out-of-sample summary.", ""]
    else:
        n = len(held)
        lines += [
            "| Method | Held-out scenes | Labels within the best's interval | AUC within the best's interval "
            "| Worst labels / best baseline's (scene) | Worst AUC − best baseline's (scene) |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for name, r in report["summary"].items():
            ratio = ("never" if r["worst_ratio_never"] else f"{r['worst_ratio_to_best_baseline']:.2f}×") if r["worst_ratio_scene"] else "–"
            ratio += f" ({r['worst_ratio_scene']})" if r["worst_ratio_scene"] else ""
            gap = f"{100 * r['worst_auc_gap_to_best_baseline']:+.2f} ({r['worst_auc_gap_scene']})" if r["worst_auc_gap_scene"] else "–"
            lines.append(f"| {display(name)} | {r['scenes']} of {n} | {r['labels_within_best']} of {r['labels_compared']} "
                         f"| {r['auc_within_best']} of {r['scenes']} | {ratio} | {gap} |")
        lines += [
            "",
            "Labels within the best's interval: the scenes where the strategy's labels to match Random are at or "
            "below the upper bound of the interval of the scene's best strategy (the fewest labels; it counts "
            "itself). AUC within: its AUC at or above the lower bound of the best AUC's interval. Best baseline: "
            f"the fewest labels (the highest AUC) among {', '.join(display(b) for b in BASELINES)} on that scene; "
            "a ratio above 1 needs more labels than it, an AUC difference is in mIoU points x100.",
            "",
        ]
    for name, b in report["scenes"].items():
        lines += [f"## {name}: {ROLES[b['role']]}", ""]
        what = f"`{b['spec']}`" + (f" ({b['dataset']})" if b.get("dataset") not in (None, name) else "")
        grans = f"; the suite reports {b['granularity']} selection (the sweep also ran {', '.join(g for g in b['granularities'] if g != b['granularity'])})" if len(b["granularities"]) > 1 else ""
        lines.append(f"Scene {what}, {b['granularity']} selection{grans}; the sweep's own report is in [{name}/reduction.md]({name}/reduction.md).")
        if b["random_final_miou"] is not None:
            lines.append(f"Target: {display(BASELINE)} reaches {_pct(b['random_final_miou'])} mIoU at {_pct(b['random_final_fraction'])} labelled.")
        lines += ["", "| Method | Labels to match Random | 95% interval | Reduction | AUC (mean mIoU) | 95% interval | Seeds |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        notes = []
        for sname, e in b["strategies"].items():
            cell, iv = _labels_cell(e)
            if e["note"]:
                notes.append(e["note"])
                cell += f" [{len(notes)}]"
            red = "–" if e["reduction"] is None else f"{e['reduction']:.2f}×"
            lo, hi = e["auc_interval"]
            seeds = str(len(e["seeds"])) + ("" if e["paired_with_random"] or sname == BASELINE else " (not Random's seeds)")
            lines.append(f"| {display(sname)} | {cell} | {iv} | {red} | {100 * e['auc']:.2f} | [{100 * lo:.2f}, {100 * hi:.2f}] "
                         f"| {seeds} |")
        if notes:
            lines.append("")
            lines += [f"[{i}] {n}." for i, n in enumerate(notes, 1)]
        lines.append("")
    if report["pending"]:
        lines += ["## Pending", "", "Not finished yet (run the suite again to go on): " + ", ".join(report["pending"]) + ".", ""]
    return "\n".join(lines)
