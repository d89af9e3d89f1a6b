"""A person's labels in a run directory (layout in semal_plugin.loop.rundir):

    labels/frame_<t>.npy   int16 [H, W] for training frame t (the regions' frame order, at the run's
                           working size): -2 not labelled yet, -1 void / skip, 0..C-1 class index;
                           a frame without a file is all -2
    labels/.lock           held (fcntl.flock) by every writer while it reads, changes and writes

Labelling step k is what the loop asks a person for before training round k: step 0 = the random
initial pool (initial.npy), step k >= 1 = rounds/<k-1>/selected.npy. A region is labelled when
none of its pixels is -2. Every change reads the frame file under the lock, sets only the pixels
it names and writes the file atomically: two browser tabs, a server and `label import` never undo
each other's work.
"""

from __future__ import annotations

import contextlib
import itertools
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_save_npy
from ..errors import InputError
from ..loop.oracle import NOT_LABELLED
from ..loop.regions import Regions
from ..loop.rundir import RunDir

try:
    import fcntl
except ImportError:  # not POSIX: the in-process lock still orders one server's threads
    fcntl = None

VOID = -1
_THREAD_LOCK = threading.Lock()


class LabelStore:
    """The labels/ folder of one run directory (module docstring)."""

    def __init__(self, run: RunDir, regions: Regions):
        self.run = run
        self.regions = regions
        self.dir = run.path / "labels"
        self.shape = regions.maps.shape[1:]

    def frame_path(self, t: int) -> Path:
        return self.dir / f"frame_{t}.npy"

    # labelling steps
    def step_path(self, k: int) -> Path:
        return self.run.initial_path if k == 0 else self.run.selected_path(k - 1)

    def step_exists(self, k: int) -> bool:
        return k >= 0 and self.step_path(k).is_file()

    def steps(self) -> list[int]:
        """The steps whose regions are known: 0, 1, ... while their files exist."""
        return list(itertools.takewhile(self.step_exists, itertools.count()))

    def step_regions(self, k: int) -> np.ndarray:
        if not self.step_exists(k):
            return np.zeros(0, np.int64)
        ids = np.sort(self.run.load_ids(self.step_path(k)))
        if ids.size and (ids.min() < 0 or ids.max() >= self.regions.num_regions):
            raise InputError(f"{self.step_path(k)}: region ids outside the run's {self.regions.num_regions} regions")
        return ids

    # frame files
    def read(self, t: int) -> np.ndarray:
        p = self.frame_path(t)
        if not p.exists():
            return np.full(self.shape, NOT_LABELLED, np.int16)
        try:
            a = np.load(p)
        except (OSError, ValueError) as e:
            raise InputError(f"{p}: not a readable label file ({e})") from None
        if a.shape != self.shape or a.dtype != np.int16:
            raise InputError(f"{p}: a label file must be int16 {self.shape[1]}x{self.shape[0]}, got {a.dtype} {a.shape}")
        return a

    def read_all(self, num_classes: int | None = None) -> np.ndarray:
        """[n_train, H, W] int16, every frame (the PersonOracle's input); with `num_classes`, a frame
        file holding a class the run does not have is an InputError naming it."""
        frames = [self.read(t) for t in range(self.regions.maps.shape[0])]
        for t, a in enumerate(frames):
            if num_classes is not None and a.size and (int(a.max()) >= num_classes or int(a.min()) < NOT_LABELLED):
                bad = int(a.max()) if int(a.max()) >= num_classes else int(a.min())
                raise InputError(f"{self.frame_path(t)}: holds the value {bad}, but the run has {num_classes} classes "
                                 f"(0..{num_classes - 1}; -1 void, {NOT_LABELLED} not labelled)")
        return np.stack(frames)

    @contextlib.contextmanager
    def lock(self):
        """Exclusive across this process's threads and other processes on the same run."""
        self.dir.mkdir(parents=True, exist_ok=True)
        with _THREAD_LOCK, open(self.dir / ".lock", "a+") as f:
            if fcntl is not None:
                fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                if fcntl is not None:
                    fcntl.flock(f, fcntl.LOCK_UN)

    def remove_stale_temporaries(self) -> int:
        """Delete the temporary frame files of writers killed mid-save (semal_plugin.atomic writes
        `.frame_<t>.<random>.tmp.npy` and renames it); under the lock no writer is mid-save."""
        if not self.dir.is_dir():
            return 0
        with self.lock():
            stale = list(self.dir.glob(".frame_*.tmp.npy"))
            for p in stale:
                p.unlink(missing_ok=True)
        return len(stale)

    def write(self, t: int, labels: np.ndarray) -> None:
        """Call with the lock held."""
        atomic_save_npy(self.frame_path(t), np.asarray(labels, np.int16))

    def unlabelled(self, k: int) -> np.ndarray:
        """Region ids of step k with at least one pixel not labelled yet."""
        ids = self.step_regions(k)
        if not ids.size:
            return ids
        waiting = np.zeros(self.regions.num_regions, bool)
        for t in np.unique(self.regions.frames[ids]):
            labels = self.read(int(t))
            waiting[np.unique(self.regions.maps[t][labels == NOT_LABELLED])] = True
        return ids[waiting[ids]]


@dataclass
class Edit:
    frame: int
    pixels: np.ndarray  # flat pixel indices
    old: np.ndarray
    value: int


class StepLabeller:
    """The changes a person makes to one labelling step: whole regions (a click), pixel sets (a
    brush stroke), undo, and whole frames (an import); every bad request is an InputError."""

    def __init__(self, store: LabelStore, step: int, num_classes: int, frame_names: list[str] | None = None):
        self.store, self.step, self.num_classes = store, step, num_classes
        regions = store.regions
        self.region_ids = store.step_regions(step)
        if not self.region_ids.size:
            raise InputError(f"{store.run.path}: labelling step {step} has no regions")
        self.in_step = np.zeros(regions.num_regions, bool)
        self.in_step[self.region_ids] = True
        self.frames = [int(t) for t in np.unique(regions.frames[self.region_ids])]
        self.frame_names = frame_names or [str(t) for t in range(regions.maps.shape[0])]
        # per frame of the step: flat pixel indices inside the step's regions and their region ids
        self.pixels = {t: np.flatnonzero(self.in_step[regions.maps[t]]) for t in self.frames}
        self._edits: dict[str, Edit] = {}
        self.edit_prefix = secrets.token_hex(3)  # edit ids are "<prefix>-<n>": new for every labeller
        self._counter = itertools.count(1)

    # checks
    def check_frame(self, t) -> int:
        if not isinstance(t, int) or isinstance(t, bool) or t not in self.pixels:
            name = self.frame_names[t] if isinstance(t, int) and 0 <= t < len(self.frame_names) else t
            frames = ", ".join(self.frame_names[f] for f in self.frames)
            raise InputError(f"frame {name} has no regions to label in step {self.step} (its frames: {frames})")
        return t

    def check_value(self, value) -> int:
        if not isinstance(value, int) or isinstance(value, bool) or not -1 <= value < self.num_classes:
            raise InputError(
                f"class {value!r} is not in the list: the run has {self.num_classes} classes (0..{self.num_classes - 1}; -1 = void / skip)"
            )
        return value

    def region_map(self, t: int) -> np.ndarray:
        """[H, W] int32 global region ids on frame t, -1 outside the step's regions."""
        m = self.store.regions.maps[t]
        return np.where(self.in_step[m], m, -1).astype(np.int32)

    # changes
    def label_region(self, t, region, value) -> str:
        """One click: the whole region gets `value`. Returns the edit id (for undo)."""
        t, value = self.check_frame(t), self.check_value(value)
        regions = self.store.regions
        ok = isinstance(region, int) and not isinstance(region, bool) and 0 <= region < regions.num_regions
        if not (ok and self.in_step[region] and regions.frames[region] == t):
            raise InputError(f"region {region!r} is not one of the regions to label in step {self.step} on frame {self.frame_names[t]}")
        return self._apply(t, np.flatnonzero(regions.maps[t].ravel() == region), value)

    def paint(self, t, pixels, value) -> str:
        """A brush stroke: the named pixels inside the step's regions get `value` (others are
        ignored: nothing outside the step is ever labelled)."""
        t, value = self.check_frame(t), self.check_value(value)
        n = self.store.shape[0] * self.store.shape[1]
        if not (isinstance(pixels, list) and all(isinstance(p, int) and not isinstance(p, bool) and 0 <= p < n for p in pixels)):
            raise InputError(f"a brush stroke must list pixel indices 0..{n - 1} of the frame")
        idx = np.intersect1d(np.asarray(pixels, np.int64), self.pixels[t])
        if not idx.size:
            raise InputError("the brush touched no region to label")
        return self._apply(t, idx, value)

    def _apply(self, t: int, idx: np.ndarray, value: int) -> str:
        with self.store.lock():
            labels = self.store.read(t)
            old = labels.ravel()[idx].copy()
            labels.ravel()[idx] = value
            self.store.write(t, labels)
        edit = f"{self.edit_prefix}-{next(self._counter)}"
        self._edits[edit] = Edit(t, idx, old, value)
        return edit

    def undo(self, edit) -> int:
        """Put back what `edit` changed, on the pixels that still hold its value (a later change,
        from any tab, stays). Returns the frame."""
        e = self._edits.pop(edit, None) if isinstance(edit, str) else None
        if e is None:
            raise InputError(f"nothing to undo: change {edit!r} is unknown to this server (undone already, or made before it started)")
        with self.store.lock():
            labels = self.store.read(e.frame)
            flat = labels.ravel()
            keep = flat[e.pixels] == e.value
            flat[e.pixels[keep]] = e.old[keep]
            self.store.write(e.frame, labels)
        return e.frame

    def record(self, frames: dict[int, np.ndarray]) -> None:
        """Whole frames at once (an import): each map's pixels inside the step's regions are taken."""
        for t in frames:
            self.check_frame(t)
        with self.store.lock():
            for t, new in frames.items():
                labels = self.store.read(t)
                labels.ravel()[self.pixels[t]] = np.asarray(new, np.int16).ravel()[self.pixels[t]]
                self.store.write(t, labels)

    # counts
    def frame_counts(self, t: int, labels: np.ndarray | None = None) -> tuple[int, int]:
        """(labelled, total) regions of the step on frame t."""
        labels = self.store.read(t) if labels is None else labels
        m = self.store.regions.maps[t].ravel()[self.pixels[t]]
        waiting = np.unique(m[labels.ravel()[self.pixels[t]] == NOT_LABELLED])
        total = len(np.unique(m))
        return total - len(waiting), total

    def counts(self) -> dict:
        per = {t: self.frame_counts(t) for t in self.frames}
        return {
            "labelled": sum(a for a, _ in per.values()),
            "total": int(self.region_ids.size),
            "frames": {str(t): {"labelled": a, "total": b} for t, (a, b) in per.items()},
        }
