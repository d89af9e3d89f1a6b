"""The active-learning loop (paper Sec. III, Alg. 1): train -> score -> select -> oracle -> retrain.

With `oracle="person"` the loop stops at every labelling step (before round 0 for the random
initial pool, after each selection) and goes on with --resume once a person has labelled the
step's regions (`semal-plugin label`; docs/labelling.md#the-labelling-page).

A run is a pure function of its resolved RunConfig: config in, run directory out (layout in
semal_plugin.loop.rundir), so a sweep can hand runs to any executor. `run` takes the steps of a
`Loop` (open, write, replay, then per round waits / round / select), which a subclass can extend.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import torch
from rich.console import Console

from ..errors import InputError
from ..field import FieldModel, get_adapter, resolve_device
from ..scene import Scene, cache_root
from ..strategies.base import get_strategy
from .display import rounds_table
from .config import RunConfig, working_scene
from .metrics import evaluate
from .oracle import GroundTruthOracle, PersonOracle, spent_fraction
from .pool import LabelledPool
from .regions import Regions, SeedsParams, cached_regions
from .rundir import RunDir
from .scoring import score_pool
from .void import void_estimate


def budget(fraction: float, num_regions: int) -> int:
    """Regions per batch: the fraction of the pool, at least one (image granularity has few)."""
    return max(1, int(round(fraction * num_regions)))


def check_budget(config: RunConfig, num_regions: int) -> None:
    """Refuse rounds that would find nothing left to select (the pool is full before them)."""
    n0 = min(num_regions, budget(config.initial_fraction, num_regions))
    k = budget(config.round_fraction, num_regions)
    possible = 1 + -(-(num_regions - n0) // k)  # round 0, then rounds while regions remain
    if config.rounds > possible:
        raise InputError(
            f"--rounds {config.rounds} is more than this budget allows: {n0} of {num_regions} regions in round 0 and "
            f"{k} a round label all of them by round {possible - 1}, so use --rounds {possible} or less"
        )


def check_output(rd: RunDir, resume: bool) -> None:
    """The run directory can be used as asked, checked before anything is written."""
    p = rd.path
    if p.exists() and not p.is_dir():
        raise InputError(f"{p}: is a file, not a run directory")
    if resume:
        if not rd.config_path.is_file():
            raise InputError(f"{p}: not a run directory (no config.json): nothing to resume")
        return
    if rd.config_path.exists():
        raise InputError(f"{p} already holds a run: pass --resume {p} to continue it, or choose another --output")
    if p.is_dir() and any(p.iterdir()):
        raise InputError(f"{p}: holds files but no run (no config.json); choose an empty or new --output")
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{parent}: not writable, so the run directory {p} cannot be created there")


def check_step_labelled(store, step: int, config: RunConfig) -> bool:
    """Resuming a person's run: every region of the step it stopped at must be labelled, unless
    --allow-partial (checked before anything is written). False when that step does not exist yet."""
    if step >= config.rounds or not store.step_exists(step):
        return False
    waiting, total = len(store.unlabelled(step)), len(store.step_regions(step))
    if waiting and not config.allow_partial:
        p = store.run.path
        raise InputError(
            f"{p}: {waiting} of the {total} regions of labelling step {step} are not labelled yet: label them with "
            f"`semal-plugin label --run {p}` (or `semal-plugin label import`), or pass --allow-partial to go on with what is there"
        )
    return True


def dataset_summary(config: RunConfig, scene: Scene, regions: Regions) -> dict:
    w, h = scene.image_size
    return {
        "name": scene.name,
        "kind": config.data,
        "path": str(config.data_path) if config.data_path else None,
        "image_size": [w, h],
        "frames": {"train": int(len(scene.train_ids)), "test": int(len(config.eval_frames(scene)))},
        "num_classes": scene.num_classes,
        "class_names": scene.class_names,
        "num_regions": regions.num_regions,
        "granularity": regions.granularity,
    }


def finished_rounds(path: Path) -> int:
    """The rounds a run directory has finished: the rows of its metrics.json (0 without one)."""
    m = RunDir(path).read_metrics()
    return len(m["rounds"]) if m else 0


RESUMABLE = ("rounds", "device", "progress", "allow_partial")
"""What resuming may change of a stored run: more rounds, the device, the progress bar,
--allow-partial. Everything else is the stored config's (`semal-plugin run --resume` refuses flags
that contradict it)."""


def resumed(stored: RunConfig, **changes) -> RunConfig:
    """The stored config of a run with what resuming may change (RESUMABLE, and `output`: where
    the run directory lies now) replaced by `changes`."""
    other = set(changes) - {*RESUMABLE, "output"}
    if other:
        raise ValueError(f"resuming cannot change {', '.join(sorted(other))} of a stored run")
    return dataclasses.replace(stored, **changes)


class Loop:
    """One run of the active-learning loop (paper Alg. 1) as named steps, which `run` takes in
    this order:

    - `open`: the config (the stored one with RESUMABLE changes when resuming), the model, strategy,
      scene, regions and oracle, and every check; nothing is written before it returns.
    - `write`: the run directory with its config, regions and metrics, and the random initial pool.
    - `replay`: the pool as the finished rounds left it, each one's selection added (and made from
      its checkpoint where it has none: round 0 shared by compare, or a last round given more rounds).
    - `waits(k)`: with a person as the oracle, whether round k must stop for labels.
    - `round(k)`: round k's field trained on the pool, saved and evaluated; then `select`, where it
      picks the regions of round k+1; pool and metrics written.

    The files of a run and their order are in semal_plugin.loop.rundir.
    """

    def __init__(self, config: RunConfig, resume: bool = False, console: Console | None = None, stop_after: int | None = None,
                 field_config=None):
        self.config, self.resume = config, resume
        # A field trained elsewhere on the run's pool (`run --resume RUN --model-config.nerfstudio-config
        # ...`): its model config; it chooses the next round in place of the last round's own field.
        self.field_config = field_config
        if field_config is not None and not resume:
            raise ValueError("field_config is the next round of a resumed run")
        if stop_after is not None and stop_after < 1:
            raise ValueError(f"stop_after must be at least 1 round, got {stop_after}")
        self.stop_after = stop_after  # finish at most this many rounds now; config.rounds stays the run's target
        self.console = console or Console()
        self.field: FieldModel | None = None
        self.stored_fields: dict[int, FieldModel] = {}  # loaded by open() on a resume (load_needed_fields)
        self.oracle = None  # GroundTruthOracle; PersonOracle of the round, once a round has begun
        self.store = None  # the person's labels (LabelStore), with --oracle person
        self.checked = False  # --resume of a person's run: check_step_labelled let its step through

    def run(self) -> Path:
        """Every step in turn (the rounds up to `stop_after`, if given); returns the run directory."""
        self.open()
        self.write()
        self.replay()
        end = self.config.rounds if self.stop_after is None else min(self.stop_after, self.config.rounds)
        for k in range(self.start, end):
            if self.waits(k):
                return self.rd.path
            self.round(k)
        self.pool.save(self.rd.pool_path)
        return self.rd.path

    def open(self) -> None:
        config = self.config.resolved()
        config.validate()
        self.rd = rd = RunDir(config.output)
        check_output(rd, self.resume)
        self.stored_rounds = None
        if self.resume:
            stored = rd.read_config()
            self.stored_rounds = stored.rounds
            config = resumed(stored, output=config.output, **{name: getattr(config, name) for name in RESUMABLE})
            finished = finished_rounds(rd.path)
            if config.rounds < finished:
                raise InputError(f"{rd.path} has {finished} finished rounds; --rounds {config.rounds} would leave some out")
            if config.rounds < stored.rounds:  # resume only adds rounds (docs/architecture.md#run-directory)
                raise InputError(f"{rd.path} was started with {stored.rounds} rounds and --resume only adds rounds: "
                                 f"--rounds {config.rounds} would remove some, so leave --rounds out or pass {stored.rounds} or more")
        if config.allow_partial and config.oracle != "person":
            raise InputError("--allow-partial applies only to --oracle person runs (the ground truth labels every region)")
        self.config = config
        self.adapter = get_adapter(config.model)
        if not self.adapter.trainable:  # refuse before anything is written to the run directory
            raise InputError(f"model '{config.model}' renders a field but cannot train one, and every round retrains: choose a trainable --model")
        self.strategy = get_strategy(config.strategy)
        self.device = resolve_device(config.device)
        self.scene = scene = working_scene(config)
        self.adapter.check_scene(scene, config.model_config)
        if self.field_config is not None:
            self.field_config = self.open_field_config(scene, finished_rounds(rd.path))
        if self.resume and rd.regions_path.exists():  # the run's own partition (a file that does not load is named)
            self.regions = regions = Regions.load(rd.regions_path)
            w, h = scene.image_size
            if regions.maps.shape != (len(scene.train_ids), h, w):
                raise InputError(f"{rd.regions_path}: the run's regions cover {regions.maps.shape[0]} frames of "
                                 f"{regions.maps.shape[2]}x{regions.maps.shape[1]}, its scene now {len(scene.train_ids)} of {w}x{h}")
        else:
            self.regions = regions = cached_regions(scene.images[scene.train_ids], config.granularity, SeedsParams(config.superpixels), cache_root() / "regions")
        self.person = config.oracle == "person"
        if not self.person:
            self.oracle = GroundTruthOracle(scene.labels[scene.train_ids], regions)
        check_budget(config, regions.num_regions)
        if self.resume:  # the stored selections, before anything is written (docs/architecture.md#run-directory)
            rd.check_selections(regions.num_regions)
            self.stored_fields = self.load_needed_fields(finished_rounds(rd.path))
        if self.person:
            from ..labelling.store import LabelStore

            self.store = LabelStore(rd, regions)
            self.checked = self.resume and check_step_labelled(self.store, finished_rounds(rd.path), config)
        if not len(scene.test_ids) and config.progress:
            self.console.print(f"[yellow]scene '{scene.name}' has no held-out test frames: rounds are trained and select, but mIoU is not evaluated (null)[/]")

    def load_needed_fields(self, finished: int) -> dict:
        """The stored fields a resume will read (a finished round that has not chosen yet; the last
        one, for a warm retrain), loaded before anything is written, so a checkpoint that does not
        load is met while the run directory is untouched."""
        rd, needed = self.rd, set()
        for j in range(finished):
            if j + 1 < self.config.rounds and not rd.selected_path(j).exists() and not (self.field_config is not None and j == finished - 1):
                needed.add(j)
        if self.config.retrain == "warm" and finished > 0 and rd.checkpoint(finished - 1).exists():
            needed.add(finished - 1)
        out = {}
        for j in sorted(needed):
            try:
                out[j] = self.adapter.load(rd.checkpoint(j), self.device)
            except InputError:
                raise
            except Exception as e:  # a truncated or foreign file: name it (each adapter's load reads its own format)
                raise InputError(f"{rd.checkpoint(j)}: round {j}'s field does not load ({type(e).__name__}: {e})") from None
        return out

    def stored_field(self, j: int) -> FieldModel:
        return self.stored_fields.pop(j) if j in self.stored_fields else self.adapter.load(self.rd.checkpoint(j), self.device)

    def open_field_config(self, scene: Scene, finished: int):
        """The outside field's config resolved and checked against the run: the last finished round
        has not chosen yet and a next round is asked for, the field is of the run's scene, and the
        adapter's `check_field_for_run` (nerfstudio: trained on this run's pool) lets it through."""
        rd, rounds = self.rd, self.config.rounds
        if finished == 0:
            raise InputError(f"{rd.path} has no finished round whose pool a field could have been trained on")
        if rd.selected_path(finished - 1).exists():
            raise InputError(f"round {finished - 1} of {rd.path} has chosen the regions of round {finished} already "
                             f"({rd.selected_path(finished - 1)}); a field brought in chooses the round after the last finished one")
        if finished >= rounds:
            raise InputError(f"{rd.path} has finished all its {rounds} rounds: pass --rounds {rounds + 1} so that the "
                             f"field chooses the regions of round {rounds}")
        cfg = getattr(self.adapter, "resolved_config", lambda c: c)(self.field_config)
        self.adapter.check_config(cfg)
        self.adapter.check_scene(scene, cfg)
        check = getattr(self.adapter, "check_field_for_run", None)
        if check is not None:
            check(cfg, rd.path, finished - 1)
        return cfg

    def write(self) -> None:
        config, rd, R = self.config, self.rd, self.regions.num_regions
        try:
            rd.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"{rd.path}: cannot create the run directory ({e.strerror})") from None
        if not self.resume:
            rd.write_config(config)
            self.regions.save(rd.regions_path)
        elif config.rounds > self.stored_rounds:  # open refused fewer: config.json never loses rounds
            rd.write_config(config)  # more rounds than stored: config.json says what the run now is
        self.metrics = rd.read_metrics() or {"dataset": dataset_summary(config, self.scene, self.regions), "rounds": []}
        # The pool of round k: the random initial set plus every earlier selection (rundir docstring).
        if rd.initial_path.exists():
            initial = rd.load_ids(rd.initial_path)
        else:
            initial = np.random.default_rng(config.seed).choice(R, size=min(R, budget(config.initial_fraction, R)), replace=False)
            rd.save_ids(rd.initial_path, np.sort(initial))
        self.pool = LabelledPool(R)
        self.pool.add(initial, 0)
        self.start = len(self.metrics["rounds"])
        self.k_batch = budget(config.round_fraction, R)

    def replay(self) -> None:
        rd = self.rd
        for j in range(self.start):
            if j + 1 < self.config.rounds:
                row = self.metrics["rounds"][j]
                if not rd.selected_path(j).exists() and self.field_config is not None and j == self.start - 1:
                    self.choose_with_field_config(j, row)
                elif not rd.selected_path(j).exists():  # a round finished elsewhere (compare shares round 0)
                    self.select(self.stored_field(j), j, row)
                self.pool.add(rd.load_ids(rd.selected_path(j)), j + 1)

    def choose_with_field_config(self, j: int, row: dict) -> None:
        """The field brought in (trained elsewhere on round j's pool) chooses round j+1 in place of
        round j's own field; round j's row records it and its held-out scores under "selected_by"."""
        config = self.config
        torch.manual_seed(config.seed)
        field = self.adapter.create(self.scene, self.field_config, self.device, config.seed)
        if config.progress:
            source = getattr(self.field_config, getattr(self.adapter, "field_source_option", ""), None) or config.model
            self.console.print(f"round {j}: the field of {source} chooses round {j + 1}", markup=False, highlight=False)
        labels = (self.oracle or PersonOracle(self.store.read_all(self.scene.num_classes), self.regions)).label_maps(self.pool)
        field.fit(self.scene, labels, progress=config.progress)
        chosen_by = {"model": config.model, "model_config": dataclasses.asdict(self.field_config)}
        chosen_by.update(evaluate(field, self.scene, config.eval_frames(self.scene)))
        self.select(field, j, row)
        row["selected_by"] = chosen_by
        self.rd.write_metrics(self.metrics)

    def waits(self, k: int) -> bool:
        """With a person as the oracle: True (pool saved, what to do printed) when regions of
        labelling step k are not labelled yet; else round k's labels become the oracle."""
        if not self.person:
            return False
        waiting = self.store.unlabelled(k)
        if len(waiting) and not (self.checked and k == self.start):  # check_step_labelled let this step through
            self.pool.save(self.rd.pool_path)
            self.console.print(
                f"Round {k} waits for a person: label the {len(waiting)} regions of labelling step {k} with "
                f"`semal-plugin label --run {self.rd.path}`, then go on with `semal-plugin run --resume {self.rd.path}`.",
                soft_wrap=True, markup=False, highlight=False,
            )
            return True
        self.oracle = PersonOracle(self.store.read_all(self.scene.num_classes), self.regions)
        return False

    def round(self, k: int) -> None:
        config, rd, pool = self.config, self.rd, self.pool
        row = {
            "round": k,
            "labelled_regions": int(pool.labelled.sum()),
            "labelled_fraction": self.oracle.labelled_fraction(pool),
            "spent_fraction": spent_fraction(self.regions, pool),
        }
        torch.manual_seed(config.seed)
        if self.field is None or config.retrain == "scratch":
            if config.retrain == "warm" and k > 0 and rd.checkpoint(k - 1).exists():
                self.field = self.stored_field(k - 1)
            else:
                self.field = self.adapter.create(self.scene, config.model_config, self.device, config.seed)
        if config.progress:
            self.console.print(f"[bold]round {k}[/]: {row['labelled_regions']} regions labelled ({100 * row['labelled_fraction']:.2f}% of pixels)")
        t0 = time.perf_counter()
        self.field.fit(self.scene, self.oracle.label_maps(pool), progress=config.progress)
        row["train_seconds"] = time.perf_counter() - t0
        rd.save_field(self.field, k)
        t0 = time.perf_counter()
        row.update(evaluate(self.field, self.scene, config.eval_frames(self.scene)))
        row["eval_seconds"] = time.perf_counter() - t0
        row["score_seconds"] = row["select_seconds"] = 0.0
        if k + 1 < config.rounds:
            pool.add(self.select(self.field, k, row), k + 1)
        pool.save(rd.pool_path)
        self.metrics["rounds"].append(row)
        rd.write_metrics(self.metrics)
        if config.progress:
            self.console.print(rounds_table(self.metrics))

    def select(self, field: FieldModel, k: int, row: dict) -> np.ndarray:
        """Round k's field picks the regions of round k+1 (kept if a stopped run already chose)."""
        config, rd, pool = self.config, self.rd, self.pool
        if rd.selected_path(k).exists():
            return rd.load_ids(rd.selected_path(k))
        t0 = time.perf_counter()
        void_aware = config.void_aware and "entropy" in self.strategy.needs
        needs = self.strategy.needs | ({"centroids"} if void_aware else set())
        stats = score_pool(field, self.scene, self.regions, pool.labelled, needs, config.pixels_per_region, seed=config.seed + k)
        if void_aware:  # expected entropy of the pixels that will get a label (loop.void)
            known = (self.oracle or PersonOracle(self.store.read_all(self.scene.num_classes), self.regions)).void_share(pool)
            stats.entropy = stats.entropy * (1.0 - void_estimate(stats.centroids, pool.labelled, known))
        row["score_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        chosen = self.strategy.select(stats, self.k_batch, np.random.default_rng([config.seed, k]))
        row["select_seconds"] = time.perf_counter() - t0
        rd.save_ids(rd.selected_path(k), chosen)
        return chosen


def run(config: RunConfig, resume: bool = False, console: Console | None = None, stop_after: int | None = None,
        field_config=None) -> Path:
    """Run (or resume) the active-learning loop; returns the run directory. `stop_after` returns
    once that many rounds (round 0 included) have finished, each with its selection of the next
    round made, while config.json keeps `config.rounds`: the Ray backend advances a run one round
    per task this way (semal_plugin.experiments.ray_sweep), and a later resume goes on from there.
    `field_config` (with `resume`): a field trained elsewhere on the run's pool, which chooses the
    regions of the next round in place of the last finished round's own field
    (docs/nerfstudio.md#a-users-field-chooses-the-next-round)."""
    return Loop(config, resume, console, stop_after, field_config).run()
