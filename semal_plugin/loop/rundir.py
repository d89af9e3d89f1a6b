"""The run directory: the one place that knows its layout. Every file is written atomically
(semal_plugin.atomic) and nothing already there is removed:

    config.json                  the resolved RunConfig (model config included)
    metrics.json                 {"dataset": {...}, "rounds": [{"round", "labelled_regions",
                                 "labelled_fraction", "spent_fraction", "miou", "per_class_iou", "accuracy", "psnr",
                                 "train_seconds", "eval_seconds", "score_seconds", "select_seconds"}, ...]};
                                 a round whose selection a field trained elsewhere made (`run --resume
                                 --model-config.nerfstudio-config`) adds "selected_by": {"model", "model_config",
                                 and that field's held-out "miou", "accuracy", ...}
    regions.npz                  the region partition of the training frames (loop.regions)
    initial.npy                  the random round-0 pool (region ids)
    pool.npz                     round in which each region was labelled (-1 = unlabelled)
    rounds/<k>/field.ckpt        the field trained on the pool of round k
    rounds/<k>/selected.npy      region ids chosen with that field for round k+1 (absent in the last)

and in a run with --oracle person (semal_plugin.labelling.store; docs/labelling.md#the-labelling-page):

    labels/frame_<t>.npy         int16 [H, W] per training frame t at the working size: -2 not
                                 labelled yet, -1 void / skip, 0..C-1 the class a person gave
    labels/.lock                 the lock every writer of labels/ holds
    label-export/<k>/            `semal-plugin label export` of labelling step k (default folder):
                                 manifest.json, images/, masks/, regions/, labelmap.txt

Labelling step k is what round k waits for: step 0 = initial.npy, step k = rounds/<k-1>/selected.npy.

The pool of round k is initial.npy plus rounds/<j>/selected.npy for j < k, so a run that stopped
anywhere resumes exactly (`--resume DIR`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_save_npy, atomic_write, atomic_write_json
from ..errors import InputError
from ..field import FieldModel, get_adapter, resolve_device
from ..scene import Scene
from .config import RunConfig, source_scene, working_size
from .pool import LabelledPool
from .regions import Regions


class RunDir:
    """Reads and writes one run directory (layout in the module docstring)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    @property
    def config_path(self) -> Path:
        return self.path / "config.json"

    @property
    def metrics_path(self) -> Path:
        return self.path / "metrics.json"

    @property
    def regions_path(self) -> Path:
        return self.path / "regions.npz"

    @property
    def initial_path(self) -> Path:
        return self.path / "initial.npy"

    @property
    def pool_path(self) -> Path:
        return self.path / "pool.npz"

    def round_dir(self, k: int) -> Path:
        return self.path / "rounds" / str(k)

    def checkpoint(self, k: int) -> Path:
        return self.round_dir(k) / "field.ckpt"

    def selected_path(self, k: int) -> Path:
        return self.round_dir(k) / "selected.npy"

    def require(self) -> None:
        """InputError unless this is a run directory."""
        if not self.path.is_dir():
            raise InputError(f"{self.path}: not a run directory ({'a file' if self.path.exists() else 'it does not exist'})")
        if not self.config_path.is_file():
            raise InputError(f"{self.path}: not a run directory (no config.json)")

    def read_config(self) -> RunConfig:
        p = self.config_path
        try:
            d = json.loads(p.read_text())
            if isinstance(d, dict) and "model_config" not in d:
                d = self._upgrade(d)
            config = RunConfig.from_json(d)
            _check_stored_types(config, p)
            return config.resolved()
        except FileNotFoundError:
            raise InputError(f"{p}: no run here (config.json is missing)") from None
        except (json.JSONDecodeError, TypeError, ValueError) as e:
            raise InputError(f"{p}: not a valid run config ({e})") from None

    def _upgrade(self, d: dict) -> dict:
        """A config.json written before run configs embedded the model config: the preset's
        config at the working width the run used (its regions' width), as that run resolved it."""
        cfg = get_adapter(d.get("model", RunConfig.model)).preset(d.get("preset", RunConfig.preset))
        width = Regions.load(self.regions_path).maps.shape[2]
        legacy = {k: v for k, v in d.items() if k != "downscale"}
        return legacy | {"model_config": dataclasses.asdict(dataclasses.replace(cfg, image_width=int(width)))}

    def write_config(self, config: RunConfig) -> None:
        atomic_write_json(self.config_path, config.to_json())

    def read_metrics(self) -> dict | None:
        p = self.metrics_path
        if not p.exists():
            return None
        try:
            m = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"{p}: not valid JSON ({e})") from None
        rows = m.get("rounds") if isinstance(m, dict) else None
        if not isinstance(rows, list) or not isinstance(m.get("dataset"), dict):
            raise InputError(f"{p}: not a semal-plugin metrics file (it needs 'dataset' and a 'rounds' list)")
        for k, row in enumerate(rows):
            if not (isinstance(row, dict) and row.get("round") == k):
                raise InputError(f"{p}: row {k} of 'rounds' is not round {k}'s metrics")
        return m

    def write_metrics(self, metrics: dict) -> None:
        atomic_write_json(self.metrics_path, metrics)

    def save_ids(self, path: Path, ids: np.ndarray) -> None:
        atomic_save_npy(path, np.asarray(ids, np.int64))

    def load_ids(self, path: Path) -> np.ndarray:
        try:
            return np.load(path).astype(np.int64)
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: not a readable selection file ({e})") from None

    def check_selections(self, num_regions: int) -> None:
        """initial.npy and every rounds/<k>/selected.npy there, in the order the pool is rebuilt
        from them: region ids of the run's partition, none listed twice, none labelled in an earlier
        step; the first file that breaks this is named (docs/architecture.md#run-directory)."""
        paths = [self.initial_path] if self.initial_path.exists() else []
        k = 0
        while self.round_dir(k).is_dir():
            paths += [self.selected_path(k)] if self.selected_path(k).exists() else []
            k += 1
        seen = np.zeros(num_regions, bool)
        for p in paths:
            ids = self.load_ids(p)
            if ids.ndim != 1:
                raise InputError(f"{p}: a selection file holds a list of region ids, got an array of shape {ids.shape}")
            outside = ids[(ids < 0) | (ids >= num_regions)]
            if outside.size:
                raise InputError(f"{p}: region id {int(outside[0])} is not one of the run's {num_regions} regions (0..{num_regions - 1})")
            values, counts = np.unique(ids, return_counts=True)
            if (counts > 1).any():
                raise InputError(f"{p}: region id {int(values[counts > 1][0])} is listed twice")
            if seen[ids].any():
                raise InputError(f"{p}: region id {int(ids[seen[ids]][0])} was labelled in an earlier step already")
            seen[ids] = True

    def save_field(self, field: FieldModel, k: int) -> None:
        """Round k's checkpoint through a temporary name (any adapter's `save`)."""
        atomic_write(self.checkpoint(k), field.save)


def _check_stored_types(config: RunConfig, path: Path) -> None:
    """Each option of a stored config has its option's type ("rounds": "two" is named here, not met
    later as a traceback); options whose default is None or a list are checked where they are used."""
    for f in dataclasses.fields(config):
        default, v = f.default, getattr(config, f.name)
        want = {bool: (bool,), int: (int,), float: (int, float), str: (str,)}.get(type(default))
        if want is None or (v is None and "None" in str(f.type)):  # no scalar default, or an optional option left unset
            continue
        if not isinstance(v, want) or (isinstance(v, bool) and type(default) is not bool):
            raise InputError(f"{path}: '{f.name}' must be {type(default).__name__}, got {json.dumps(v)}")


@dataclass
class OpenRun:
    """A run directory opened for reading (export, view, report); its scene loads when first asked for."""

    run: RunDir
    config: RunConfig
    regions: Regions
    pool_round_of: np.ndarray
    device: str = "auto"

    @functools.cached_property
    def source_scene(self) -> Scene:
        """The scene at its own resolution (`loop.config.source_scene`)."""
        return source_scene(self.config)

    @functools.cached_property
    def scene(self) -> Scene:
        """The scene at the run's working size, as the run trained on it (`loop.config.working_scene`)."""
        return self.source_scene.resized(*working_size(self.config, self.source_scene.image_size))

    def field(self, k: int) -> FieldModel:
        ckpt = self.run.checkpoint(k)
        if not ckpt.exists():
            raise InputError(f"{ckpt}: round {k} has no trained field")
        return get_adapter(self.config.model).load(ckpt, resolve_device(self.device))

    def selected(self, k: int) -> np.ndarray:
        p = self.run.selected_path(k)
        if not p.exists():
            raise InputError(f"{p}: round {k} made no selection")
        return self.run.load_ids(p)


def open_run(path: Path, device: str = "auto") -> OpenRun:
    """Open a run for reading; fields load on `device` (a CUDA-trained run opens on a CPU machine)."""
    run = RunDir(path)
    run.require()
    config = run.read_config()
    regions = Regions.load(run.regions_path)
    run.check_selections(regions.num_regions)
    pool = LabelledPool.load(run.pool_path)
    return OpenRun(run, config, regions, pool.round_of, device)
