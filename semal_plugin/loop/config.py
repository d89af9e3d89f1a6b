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

DataKind = Literal["synthetic", "replica", "scannet", "nerfstudio"]
Granularity = Literal["superpixel", "image"]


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
    data_path: Path | None = None
    """scene directory; for synthetic, default: the cached built-in room of --scene-seed"""
    scene_seed: int = 0
    """which built-in synthetic room (only for --data synthetic without --data-path)"""
    granularity: Granularity = "superpixel"
    seed: int = 0
    """seeds the round-0 pool, training and pixel sampling"""
    rounds: int = 4
    initial_fraction: float = 0.05
    round_fraction: float = 0.05
    retrain: Literal["scratch", "warm"] = "scratch"
    """scratch: a new field each round (the paper's); warm: continue from the last round's weights"""
    output: Path | None = None
    """run directory, default runs/<model>-<strategy>-<granularity>-seed<seed>"""
    device: str = "auto"
    superpixels: int = 300
    """SEEDS superpixels per training image (paper Sec. IV-C)"""
    pixels_per_region: int | None = 32
    """pixels rendered per region when scoring (seeded subset); None scores every pixel"""
    progress: bool = True

    def resolved(self) -> "RunConfig":
        """The output folder and the model config filled in, and the config checked."""
        adapter = get_adapter(self.model)
        cfg = self.model_config if self.model_config is not None else adapter.preset(self.preset)
        if not isinstance(cfg, adapter.config_class):
            raise InputError(
                f"the model config is a {type(cfg).__name__}, but model '{self.model}' takes a {adapter.config_class.__name__}"
            )
        out = self.output if self.output is not None else Path("runs") / f"{self.model}-{self.strategy}-{self.granularity}-seed{self.seed}"
        return dataclasses.replace(self, output=Path(out), model_config=cfg)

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
        for k in ("data_path", "output"):
            if kw.get(k) is not None:
                kw[k] = Path(kw[k])
        if isinstance(kw.get("model_config"), dict):
            kw["model_config"] = config_from_dict(get_adapter(kw.get("model", cls.model)).config_class, kw["model_config"])
        return cls(**kw)


def working_scene(config: RunConfig):
    """The run's scene at the model's working width (`image_width`; the aspect ratio kept, never
    upsampled). `config` must be resolved."""
    from ..scene import load_scene

    scene = load_scene(config.data, config.data_path, seed=config.scene_seed)
    width = config.model_config.image_width
    w, h = scene.image_size
    if 0 < width < w:
        scene = scene.resized(width, max(1, round(width * h / w)))
    return scene
