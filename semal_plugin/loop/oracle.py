"""The simulated annotator: reveals ground-truth labels of the regions in the labelled pool."""

from __future__ import annotations

import numpy as np

from .pool import UNLABELLED, LabelledPool
from .regions import Regions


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
