"""`RunConfig`: everything one active-learning run depends on, resolved before it starts.

Configs follow nerfstudio's pattern: the adapter's config is a dataclass, a preset is a named
instance of it, and the run config embeds the chosen model's config, so every option of a preset
can be changed (`--model-config.steps 3000` on the command line) and config.json stores the
whole resolved config: a run is reproducible from that file alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..errors import InputError
from ..field import FieldConfig, get_adapter
from ..field.checkpoint import config_from_dict
from ..scene import DataKind  # the data kinds live with their loaders (semal_plugin.scene.KINDS)

Granularity = Literal["superpixel", "image"]
Oracle = Literal["ground_truth", "person"]


SEED_LIMIT = 2**32  # seeds are numpy's, torch's and derived ones (seed * 1_000_003 + step): 32 bits keep all in range


def check_seed(value: int, option: str) -> None:
    """One InputError unless `value` is a seed of 32 bits; `option` names the flag (--seed, --seeds)."""
    if not 0 <= value < SEED_LIMIT:
        raise InputError(f"{option} must be an integer in 0..{SEED_LIMIT - 1}, got {value}")

@dataclass
class RunConfig:
    """One active-learning run (paper Sec. IV-B: 4 rounds, 5% random start, +5% per round)."""

    model: str = "semantic_nerf"
    """field adapter, from the semal_plugin.adapters entry points"""
    preset: str = "fast"
    """named config of the model (the built-ins have tiny, fast, paper)"""
    model_config: FieldConfig | None = None
    """the model's options; default: the preset's"""
    strategy: str = "maxmin"
    """selection strategy, from the semal_plugin.strategies entry points"""
    data: DataKind = "synthetic"
    """the scene's kind: the built-in synthetic room, or a Replica, ScanNet or nerfstudio
    (transforms.json) scene at --data-path (docs/architecture.md#data-layout)"""
    data_path: Path | None = None
    """scene directory; for synthetic, default: the cached built-in room of --scene-seed"""
    scene_seed: int = 0
    """which built-in synthetic room (only for --data synthetic without --data-path)"""
    scene_frames: int | None = None
    """frames on the built-in room's camera loop, every 5th a training frame as in Replica's split (default 150 = 30 training frames; 900 = the paper's 180)"""
    scene_void: bool = False
    """the built-in room as a real capture looks: unannotated surfaces and sensor-depth holes are void (docs/results.md#void)"""
    depth: bool = True
    """--no-depth: withhold the scene's sensor depth, as an RGB-only capture of it (fields then sample without the depth-guided grid; centroids come from rendered depth)"""
    granularity: Granularity = "superpixel"
    """what is labelled at a time: one SEEDS superpixel or one whole training image (paper Table 2)"""
    seed: int = 0
    """seeds the round-0 pool, training and pixel sampling"""
    rounds: int = 4
    """rounds of training and evaluation, round 0 included; each but the last ends by selecting"""
    initial_fraction: float = 0.05
    """share of the regions labelled at random for round 0 (at least one region)"""
    round_fraction: float = 0.05
    """share of the regions the strategy selects after each round but the last (at least one region)"""
    retrain: Literal["scratch", "warm"] = "scratch"
    """scratch: a new field each round (the paper's); warm: continue from the last round's weights"""
    output: Path | None = None
    """run directory, default runs/<model>-<strategy>-<granularity>-seed<seed>"""
    device: str = "auto"
    """torch device to train and render on: auto (CUDA when present, else the CPU), cpu, cuda, cuda:N, mps"""
    superpixels: int = 300
    """SEEDS superpixels per training image (paper Sec. IV-C)"""
    eval_stride: int = 1
    """evaluate every n-th held-out test frame (1 = all of them, the paper's protocol; docs/results.md#paper-scale)"""
    pixels_per_region: int | None = 32
    """pixels rendered per region when scoring (seeded subset); None scores every pixel"""
    progress: bool = True
    """print each round's training progress and the table of finished rounds"""
    oracle: Oracle = "ground_truth"
    """who labels the chosen regions: the scene's ground truth, or a person (the run stops at each labelling step: `semal-plugin label`, then --resume)"""
    classes: Path | None = None
    """class names {"id": "name"} (JSON) for --data replica or nerfstudio; a scene without labels (--oracle person) takes its classes from here"""
    allow_partial: bool = False
    """with --oracle person and --resume: go on although regions of the step are not labelled (spent budget, no labels)"""
    void_aware: bool = False
    """discount each region's entropy by its expected void share, estimated from the void that the nearest labelled regions in 3D turned out to hold (ours; off = the paper's; docs/departures.md#void-aware-selection)"""

    def resolved(self) -> "RunConfig":
        """The output folder and the model config filled in, and the config checked."""
        adapter = get_adapter(self.model)
        cfg = self.model_config if self.model_config is not None else adapter.preset(self.preset)
        if not isinstance(cfg, adapter.config_class):
            raise InputError(
                f"the model config is a {type(cfg).__name__}, but model '{self.model}' takes a {adapter.config_class.__name__}"
            )
        # An adapter may fill in what its config leaves to a file (nerfstudio: a loaded model's sizes).
        cfg = getattr(adapter, "resolved_config", lambda c: c)(cfg)
        out = self.output if self.output is not None else Path("runs") / f"{self.model}-{self.strategy}-{self.granularity}-seed{self.seed}"
        return dataclasses.replace(self, output=Path(out), model_config=cfg)

    def validate(self) -> None:
        """Every option checked (config resolved) before a run reads a scene or writes a file."""
        if self.rounds < 1:
            raise InputError(f"--rounds must be at least 1, got {self.rounds}")
        for name in ("initial_fraction", "round_fraction"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise InputError(f"--{name.replace('_', '-')} must lie in (0, 1], got {v}")
        if self.eval_stride < 1:
            raise InputError(f"--eval-stride must be at least 1 (every test frame), got {self.eval_stride}")
        if self.pixels_per_region is not None and self.pixels_per_region < 1:
            raise InputError(f"--pixels-per-region must be positive, got {self.pixels_per_region}")
        if self.superpixels < 1:
            raise InputError(f"--superpixels must be at least 1 per image, got {self.superpixels}")
        check_seed(self.seed, "--seed")
        check_seed(self.scene_seed, "--scene-seed")
        if self.output == Path("."):
            raise InputError("--output must name a run directory, not the current directory")
        if self.scene_frames is not None and self.scene_frames < 5:
            raise InputError(f"--scene-frames must be at least 5 (one training and one test frame), got {self.scene_frames}")
        if self.scene_frames is not None and (self.data != "synthetic" or self.data_path is not None):
            raise InputError("--scene-frames applies to the built-in room (--data synthetic without --data-path)")
        if self.scene_void and (self.data != "synthetic" or self.data_path is not None):
            where = self.data if self.data != "synthetic" else f"a scene read from {self.data_path}"
            raise InputError(f"--scene-void applies to the built-in room (--data synthetic without --data-path), not {where}")
        if self.classes is not None and self.data not in ("replica", "nerfstudio"):
            raise InputError(f"--classes applies to --data replica or nerfstudio, not {self.data}")
        if self.classes is not None and not Path(self.classes).is_file():
            raise InputError(f"{self.classes}: --classes file not found")
        get_adapter(self.model).check_config(self.model_config)

    def eval_frames(self, scene):
        """The held-out frames a round is scored on: every eval_stride-th test frame."""
        return scene.test_ids[:: self.eval_stride]

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}

    @classmethod
    def from_json(cls, d: dict) -> "RunConfig":
        """A RunConfig from config.json; the model config comes back as its adapter's class."""
        if not isinstance(d, dict):
            raise TypeError(f"expected a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("data_path", "output", "classes"):
            if kw.get(k) is not None:
                kw[k] = Path(kw[k])
        if isinstance(kw.get("model_config"), dict):
            kw["model_config"] = config_from_dict(get_adapter(kw.get("model", cls.model)).config_class, kw["model_config"])
        return cls(**kw)


def source_scene(config: RunConfig):
    """The run's scene at its own resolution, as the loader reads it (`export labels` renders at
    this size). `config` must be resolved."""
    from ..scene import load_scene

    options = {} if config.classes is None else {"classes_file": Path(config.classes)}
    if config.scene_void:
        options["void"] = True
    if config.scene_frames is not None:
        options["num_frames"] = config.scene_frames
    if not config.depth:
        options["depth"] = False
    if config.oracle == "person" and config.data in ("replica", "nerfstudio"):
        options["labels_optional"] = True  # a person labels the scene: it may have no labels yet
    return load_scene(config.data, config.data_path, seed=config.scene_seed, **options)


def working_size(config: RunConfig, size: tuple[int, int]) -> tuple[int, int]:
    """(W, H) at the model's working width (`image_width`) for a source image of `size`: the
    aspect ratio kept, never upsampled."""
    width, (w, h) = config.model_config.image_width, size
    return (width, max(1, round(width * h / w))) if 0 < width < w else (w, h)


def working_scene(config: RunConfig):
    """The run's scene at the model's working size (`working_size`). `config` must be resolved."""
    scene = source_scene(config)
    return scene.resized(*working_size(config, scene.image_size))
