"""The scene suite's statistics (`semal-plugin suite`, docs/results.md#the-scene-suite): per-seed
curves, the area under the mIoU-vs-labels curve and a bootstrap over seeds. The point estimates
are the sweep report's (semal_plugin.experiments.report: Table 1's fraction on the mean curve);
the intervals resample seeds."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_bytes, atomic_write_json
from .report import (
    BASELINE,
    MATCH_TOL,
    RunResult,
    _pct,
    _scene_name,
    _strategy_key,
    aggregate,
    display,
    fraction_to_reach,
    reduction_block,
)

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
