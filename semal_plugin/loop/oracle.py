"""The annotators of the loop (paper Alg. 1's oracle). Both give per-frame training label maps for
the regions of the labelled pool, the share of pixels they labelled, the share of pixels that were
shown to them (`spent_fraction`: void included, what a person spends) and the void share of every
labelled region (what `--void-aware` learns from; docs/departures.md#void-aware-selection):

- GroundTruthOracle, the simulated annotator: reveals ground-truth labels of the pooled regions;
- PersonOracle: what a person gave the pooled regions with `semal-plugin label` (or `label import`),
  read from the run directory's labels/ (semal_plugin.labelling.store).
"""

from __future__ import annotations

import numpy as np

from .pool import UNLABELLED, LabelledPool
from .regions import Regions

NOT_LABELLED = -2  # a person's label map: not labelled yet; -1 = void / skip; 0..C-1 = class


def spent_fraction(regions: Regions, pool: LabelledPool) -> float:
    """Share of all training pixels inside pooled regions: what the annotator was shown, void
    pixels included (each pooled region is opened and looked at whole)."""
    return float(regions.sizes[pool.labelled].sum() / max(regions.maps.size, 1))


def _void_share(regions: Regions, pool: LabelledPool, classed_pixels: np.ndarray) -> np.ndarray:
    """[R] share of each pooled region's pixels that got no class; NaN for regions not pooled."""
    out = np.full(regions.num_regions, np.nan)
    ids = np.flatnonzero(pool.labelled)
    out[ids] = 1.0 - classed_pixels[ids] / np.maximum(regions.sizes[ids], 1)
    return out


class GroundTruthOracle:
    def __init__(self, train_labels: np.ndarray, regions: Regions):
        if train_labels.shape != regions.maps.shape:
            raise ValueError(f"labels {train_labels.shape} and regions {regions.maps.shape} differ in shape")
        self.labels = train_labels
        self.regions = regions
        valid = train_labels >= 0
        # Labellable (non-void) pixels per region: the budget is reported as a share of these.
        self.valid_pixels = np.bincount(regions.maps[valid], minlength=regions.num_regions)
        self.total_valid = int(valid.sum())

    def label_maps(self, pool: LabelledPool) -> np.ndarray:
        """Per-frame training label maps: ground truth inside labelled regions, -1 elsewhere."""
        return np.where(pool.labelled[self.regions.maps], self.labels, UNLABELLED).astype(np.int64)

    def labelled_fraction(self, pool: LabelledPool) -> float:
        return float(self.valid_pixels[pool.labelled].sum() / max(self.total_valid, 1))

    def void_share(self, pool: LabelledPool) -> np.ndarray:
        return _void_share(self.regions, pool, self.valid_pixels)


class PersonOracle:
    """A person's labels: `person_labels` [n_train, H, W] holds -2 (not labelled yet), -1 (void /
    skip) or a class 0..C-1 per pixel. Only pixels of pooled regions are used, so labels given to
    regions outside the pool never reach training."""

    def __init__(self, person_labels: np.ndarray, regions: Regions):
        if person_labels.shape != regions.maps.shape:
            raise ValueError(f"labels {person_labels.shape} and regions {regions.maps.shape} differ in shape")
        self.labels = person_labels
        self.regions = regions

    def _classed(self, pool: LabelledPool) -> np.ndarray:
        return pool.labelled[self.regions.maps] & (self.labels >= 0)

    def label_maps(self, pool: LabelledPool) -> np.ndarray:
        """Per-frame training label maps: the person's classes inside pooled regions, -1 elsewhere
        (void / skip and not-yet-labelled pixels train colour only)."""
        return np.where(self._classed(pool), self.labels, UNLABELLED).astype(np.int64)

    def labelled_fraction(self, pool: LabelledPool) -> float:
        """Share of all training pixels that the person gave a class (void / skip pixels are spent
        budget but not labelled; without ground truth, void pixels are not known in advance)."""
        return float(self._classed(pool).sum() / max(self.labels.size, 1))

    def void_share(self, pool: LabelledPool) -> np.ndarray:
        classed = np.bincount(self.regions.maps[self.labels >= 0], minlength=self.regions.num_regions)
        return _void_share(self.regions, pool, classed)
