"""A run directory opened at one labelling step: what the page, `label export` and `label import`
share (the run's config, scene at its working size, its training frames at the scene's own size,
regions, classes and the label store)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..loop.config import RunConfig, source_scene, working_size
from ..loop.regions import Regions
from ..loop.rundir import RunDir
from ..scene import Scene
from .store import LabelStore, StepLabeller


@dataclass
class Labelling:
    run: RunDir
    config: RunConfig
    regions: Regions
    store: LabelStore
    step: int

    @functools.cached_property
    def _loaded(self) -> tuple[Scene, np.ndarray]:
        """The scene at the working size (loop.config.working_scene, from one load) and the training
        frames' RGB at the scene's own size (the page shows these: labels stay at the working size)."""
        source = source_scene(self.config)
        scene = source.resized(*working_size(self.config, source.image_size))
        return scene, source.images[source.train_ids]

    @functools.cached_property
    def scene(self) -> Scene:
        scene = self._loaded[0]
        w, h = scene.image_size
        if (h, w) != self.regions.maps.shape[1:]:
            raise InputError(
                f"{self.run.regions_path}: regions are {self.regions.maps.shape[2]}x{self.regions.maps.shape[1]} but the scene "
                f"loads at {w}x{h}: the scene changed since the run started"
            )
        return scene

    @functools.cached_property
    def frame_names(self) -> list[str]:
        """Per training frame (the regions' order), the scene's file stem."""
        return [self.scene.frame_names[int(i)] for i in self.scene.train_ids]

    @functools.cached_property
    def labeller(self) -> StepLabeller:
        # a frame file holding a value that is no class of the run is named, as `run --resume` does
        self.store.read_all(self.scene.num_classes)
        return StepLabeller(self.store, self.step, self.scene.num_classes, self.frame_names)

    def at_step(self, step: int) -> "Labelling":
        """The same run at another labelling step, sharing the loaded scene (the server follows a
        resumed run without loading it again)."""
        other = Labelling(self.run, self.config, self.regions, self.store, step)
        for name in ("_loaded", "scene", "frame_names"):
            if name in self.__dict__:
                other.__dict__[name] = self.__dict__[name]
        return other

    def classes(self) -> list[dict]:
        """index (the label), id (the scene's raw id), name, colour (page_palette: the page's
        own, farther apart than the export's)."""
        palette = page_palette(self.scene.num_classes)
        return [
            {"index": i, "id": int(cid), "name": name, "colour": [int(c) for c in palette[i]]}
            for i, (cid, name) in enumerate(zip(self.scene.class_ids, self.scene.class_names))
        ]

    def image(self, t: int) -> np.ndarray:
        """[H, W, 3] uint8 RGB of training frame t at the working size."""
        return self.scene.images[int(self.scene.train_ids[t])]

    def source_image(self, t: int) -> np.ndarray:
        """[H0, W0, 3] uint8 RGB of training frame t at the scene's own size (source_scene)."""
        self.scene  # the size check
        return self._loaded[1][t]


# What the page must not be confused with: its outline of unlabelled regions (the export's
# HIGHLIGHT magenta), void / skip's dark grey, and the white of its cursor and flash.
_RESERVED = np.array([[255, 0, 255], [40, 40, 40], [255, 255, 255]], np.uint8)


@functools.lru_cache(maxsize=8)
def page_palette(num_classes: int) -> np.ndarray:
    """[C, 3] uint8 class colours for the labelling page, as far apart as a greedy choice makes
    them: each next colour is the one of a 16-level RGB grid farthest (CIELAB, CIE76) from those
    taken and from _RESERVED, Glasbey et al.'s "Colour displays for categorical images" (2007)
    method. The same C always gives the same colours (docs/labelling.md#the-labelling-page)."""
    import cv2

    levels = np.linspace(0, 255, 16).round().astype(np.uint8)
    grid = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), -1).reshape(-1, 3)

    def lab(rgb: np.ndarray) -> np.ndarray:
        return cv2.cvtColor(rgb.reshape(1, -1, 3).astype(np.float32) / 255, cv2.COLOR_RGB2LAB)[0]

    cand = lab(grid)
    nearest = np.full(len(grid), np.inf)
    for c in lab(_RESERVED):
        nearest = np.minimum(nearest, np.linalg.norm(cand - c, axis=1))
    chosen = []
    for _ in range(num_classes):
        i = int(np.argmax(nearest))
        chosen.append(i)
        nearest = np.minimum(nearest, np.linalg.norm(cand - cand[i], axis=1))
    return grid[chosen] if chosen else np.zeros((0, 3), np.uint8)


def open_labelling(path: Path, step: int | None = None) -> Labelling:
    """The run in `path` at labelling step `step` (default: the latest step not fully labelled);
    InputError when the run has nothing for a person to label."""
    run = RunDir(Path(path))
    run.require()
    config = run.read_config()
    if config.oracle != "person":
        raise InputError(
            f"{run.path} is a run with --oracle {config.oracle}: its labels come from the scene, so it has no labelling step "
            "(start a run with --oracle person to label with a person)"
        )
    regions = Regions.load(run.regions_path)
    store = LabelStore(run, regions)
    steps = store.steps()
    if not steps:
        raise InputError(f"{run.path}: no labelling step yet (no initial.npy): start the run with `semal-plugin run` first")
    if step is None:
        waiting = [k for k in steps if len(store.unlabelled(k))]
        if not waiting:
            raise InputError(
                f"{run.path}: every region of labelling steps 0..{steps[-1]} is labelled, so it is at no labelling step: "
                f"go on with `semal-plugin run --resume {run.path}` (or pass --round K to correct step K)"
            )
        step = waiting[-1]
    elif step not in steps:
        raise InputError(
            f"{run.path}: there is no labelling step {step}; this run has steps 0..{steps[-1]} "
            "(step 0 = initial.npy, step k = rounds/<k-1>/selected.npy)"
        )
    return Labelling(run, config, regions, store, step)


def next_round(path: Path, report=lambda phase: None) -> Path:
    """What `semal-plugin run --resume DIR` (no other flag) does to the run in `path`: train the
    round its labelled step waits for, evaluate it, choose the next step's regions (the page's
    "next round" button runs this in the background). `report(phase)` hears each phase; the loop's
    own messages are swallowed (the page shows the phases)."""
    import io

    from rich.console import Console

    from ..loop.controller import Loop, resumed

    rd = RunDir(Path(path))
    rd.require()
    stored = rd.read_config()
    # as cli/main.py's resume_config with no flag given: the stored rounds, device auto
    config = resumed(stored, output=rd.path, rounds=stored.rounds, device="auto", progress=False, allow_partial=False)

    class Reporting(Loop):
        def open(self):
            report("opening the run and its scene")
            super().open()

        def round(self, k):
            report(f"training and evaluating round {k}")
            super().round(k)

        def select(self, field, k, row):
            report(f"scoring the pool and choosing the regions of step {k + 1}")
            return super().select(field, k, row)

    return Reporting(config, resume=True, console=Console(file=io.StringIO())).run()


def step_summary(lab: Labelling) -> str:
    """One line on the step from the label files and regions alone (no scene: the server prints
    it at once, before the scene has loaded)."""
    ids = lab.store.step_regions(lab.step)
    done = len(ids) - len(lab.store.unlabelled(lab.step))
    frames = len(np.unique(lab.regions.frames[ids]))
    return f"labelling step {lab.step} of {lab.run.path}: {done} of {len(ids)} regions labelled on {frames} frames"


def frame_index(lab: Labelling) -> dict[str, int]:
    return {name: t for t, name in enumerate(lab.frame_names)}

