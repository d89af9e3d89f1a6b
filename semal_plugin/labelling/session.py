"""A run directory opened at one labelling step: what the page, `label export` and `label import`
share (the run's config, scene at its working size, regions, classes and the label store)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..loop.config import RunConfig, working_scene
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
    def scene(self) -> Scene:
        scene = working_scene(self.config)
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
        return StepLabeller(self.store, self.step, self.scene.num_classes, self.frame_names)

    def classes(self) -> list[dict]:
        """index (the label), id (the scene's raw id), name, colour (semal_plugin.tools.export)."""
        from ..tools.export import class_palette

        palette = class_palette(self.scene.num_classes)
        return [
            {"index": i, "id": int(cid), "name": name, "colour": [int(c) for c in palette[i]]}
            for i, (cid, name) in enumerate(zip(self.scene.class_ids, self.scene.class_names))
        ]

    def image(self, t: int) -> np.ndarray:
        """[H, W, 3] uint8 RGB of training frame t at the working size."""
        return self.scene.images[int(self.scene.train_ids[t])]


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


def step_summary(lab: Labelling) -> str:
    c = lab.labeller.counts()
    return f"labelling step {lab.step} of {lab.run.path}: {c['labelled']} of {c['total']} regions labelled on {len(lab.labeller.frames)} frames"


def frame_index(lab: Labelling) -> dict[str, int]:
    return {name: t for t, name in enumerate(lab.frame_names)}

