"""The active-learning loop (paper Sec. III, Alg. 1): train -> score -> select -> oracle -> retrain.

Run directory layout (every file written atomically, nothing already there is ever removed):
    config.json                  the resolved RunConfig
    metrics.json                 {"dataset": {...}, "rounds": [{"round", "labelled_regions",
                                 "labelled_fraction", "miou", "per_class_iou", "accuracy",
                                 "train_seconds", "score_seconds", "select_seconds"}, ...]}
    regions.npz                  the region partition of the training frames (semal_plugin.regions)
    pool.npz                     round in which each region was labelled (-1 = unlabelled)
    rounds/<k>/field.ckpt        the field trained on the pool of round k
    rounds/<k>/selected.npy      region ids chosen with that field for round k+1 (absent in the last)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal


@dataclass
class RunConfig:
    model: str = "semantic_nerf"
    strategy: str = "maxmin"
    data: Literal["synthetic", "replica", "scannet", "nerfstudio"] = "synthetic"
    data_path: Path | None = None  # default for synthetic: the cached built-in scene of --seed 0
    granularity: Literal["superpixel", "image"] = "superpixel"
    preset: Literal["tiny", "fast", "paper"] = "fast"
    seed: int = 0
    rounds: int = 4
    initial_fraction: float = 0.05
    round_fraction: float = 0.05
    retrain: Literal["scratch", "warm"] = "scratch"
    output: Path | None = None  # default: runs/<model>-<strategy>-<granularity>-seed<seed>
    device: str = "auto"
    downscale: float | None = None  # working resolution = source / downscale; default per preset
    superpixels: int = 300
    pixels_per_region: int | None = 32  # None = score every pixel
