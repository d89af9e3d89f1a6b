"""The labelled pool: which regions are labelled, and in which round."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from ..atomic import atomic_save_npz
from ..errors import InputError

UNLABELLED = -1


class LabelledPool:
    def __init__(self, num_regions: int, round_of: np.ndarray | None = None):
        self.round_of = np.full(num_regions, UNLABELLED, np.int16) if round_of is None else np.asarray(round_of, np.int16)
        if self.round_of.shape != (num_regions,):
            raise ValueError(f"round_of has shape {self.round_of.shape}, expected ({num_regions},)")

    @property
    def num_regions(self) -> int:
        return int(self.round_of.shape[0])

    @property
    def labelled(self) -> np.ndarray:
        return self.round_of != UNLABELLED

    def labelled_ids(self) -> np.ndarray:
        return np.flatnonzero(self.labelled)

    def add(self, region_ids: np.ndarray, round_index: int) -> None:
        ids = np.asarray(region_ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_regions):
            raise ValueError("region id out of range")
        if len(np.unique(ids)) != len(ids) or self.labelled[ids].any():
            raise ValueError("a region is selected twice or is already labelled")
        self.round_of[ids] = round_index

    def save(self, path: Path) -> None:
        atomic_save_npz(path, round_of=self.round_of)

    @classmethod
    def load(cls, path: Path) -> "LabelledPool":
        try:
            with np.load(path) as z:
                round_of = z["round_of"]
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:  # a truncated file too
            raise InputError(f"{path}: not a readable pool file ({e or type(e).__name__})") from None
        return cls(len(round_of), round_of)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LabelledPool) and np.array_equal(self.round_of, other.round_of)
