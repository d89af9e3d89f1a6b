"""The seam of semal-plugin: `FieldModel`, its config and presets, `RenderOutput`, the adapter lookup,
and the optional capabilities a field may declare (`TrainsInSteps`, `ExportsOnnx`).

Adapters know radiance fields and nothing else: they see a `Scene` and per-frame label maps
(-1 = not labelled), never regions, strategies or budgets. The contract, method by method, is
docs/extending.md#the-fieldmodel-contract; the capabilities are docs/extending.md#optional-capabilities.
"""

from __future__ import annotations

import dataclasses
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch

from ..errors import InputError
from ..geometry.rays import frame_rays, pixel_rays, to_tensors
from ..plugins import ADAPTER_GROUP, load_plugin
from ..scene import Scene


@dataclass(frozen=True)
class FieldConfig:
    """What every adapter's config holds; an adapter's own config dataclass subclasses it, and a
    preset is a named instance of that class (`FieldModel.presets`)."""

    image_width: int = 320
    """working width in pixels the field trains and renders at (the height keeps the aspect ratio;
    scenes narrower than this are used as they are, never upsampled); 0 = the scene's own width"""


@dataclass
class RenderOutput:
    """What a field renders for N rays. `features` defaults to the rendered logits (paper Sec. IV-C)."""

    logits: torch.Tensor  # [N, C] composited semantic logits, sum_i w_i s_i
    depth: torch.Tensor  # [N] D(r) = sum_i T_i (1 - exp(-sigma_i delta_i)) t_i (paper Sec. III-B)
    rgb: torch.Tensor | None = None  # [N, 3] in [0, 1]
    features: torch.Tensor | None = None  # [N, F]

    def __post_init__(self) -> None:
        if self.features is None:
            self.features = self.logits


@dataclass
class TrainStats:
    steps: int
    seconds: float
    rays_per_s: float
    samples_per_ray: float
    final_loss: float


class FieldModel(ABC):
    """A semantic radiance field that can be fitted under sparse labels and rendered along rays."""

    name: ClassVar[str] = ""
    config_class: ClassVar[type[FieldConfig]] = FieldConfig
    presets: ClassVar[dict[str, FieldConfig]] = {}  # preset name -> config_class instance
    trainable: ClassVar[bool] = True  # False: renders a field trained elsewhere (e.g. `onnx`); `run` refuses it

    @classmethod
    def preset(cls, name: str) -> FieldConfig:
        """The config of a named preset."""
        if name not in cls.presets:
            have = ", ".join(cls.presets) or "none (this model has no presets)"
            raise InputError(f"unknown preset '{name}' for model '{cls.name}': choose one of {have}")
        return cls.presets[name]

    @classmethod
    def check_config(cls, config: FieldConfig) -> None:
        """Refuse, with one InputError naming the option, a config this adapter cannot run; called
        before a run writes anything. Adapters with options of their own extend it (check_bounds)."""
        for f in dataclasses.fields(config):
            v = getattr(config, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise InputError(f"--model-config.{flag(f.name)} must be a finite number, got {v}")
        if config.image_width < 0:
            raise InputError(f"--model-config.image-width must be 0 (the scene's width) or positive, got {config.image_width}")

    @classmethod
    def check_scene(cls, scene: Scene, config: FieldConfig) -> None:
        """Refuse, with one InputError, a scene that this config cannot be used with (a field trained
        elsewhere for other classes); called before a run writes anything. Most adapters take any."""

    @classmethod
    @abstractmethod
    def create(cls, scene: Scene, config: FieldConfig, device: torch.device, seed: int) -> "FieldModel":
        """An untrained field for this scene (its classes and bounds) with this config."""

    @abstractmethod
    def fit(self, scene: Scene, labels: np.ndarray, progress: bool = True) -> TrainStats:
        """Train on the scene's training frames.

        labels: [len(scene.train_ids), H, W] integer class maps, -1 = not labelled. The colour loss
        uses every training pixel; cross-entropy only labelled ones. Calling fit again continues
        from the current weights (the controller's warm retraining).
        """

    @abstractmethod
    def render_rays(self, origins: torch.Tensor, directions: torch.Tensor) -> RenderOutput:
        """Render rays (world frame, directions with unit camera-z) without gradients, in chunks."""

    @abstractmethod
    def save(self, path: Path) -> None:
        """Write a checkpoint that `load` reads back into an identical field."""

    @classmethod
    @abstractmethod
    def load(cls, path: Path, device: torch.device) -> "FieldModel":
        ...

    @property
    @abstractmethod
    def device(self) -> torch.device:
        ...

    # Concrete conveniences built on render_rays.
    def render_pixels(self, scene: Scene, frame: int, u: np.ndarray, v: np.ndarray) -> RenderOutput:
        o, d = pixel_rays(scene.intrinsics[frame], scene.poses[frame], u, v)
        return self.render_rays(*to_tensors(o, d, self.device))

    def render_frame(self, scene: Scene, frame: int) -> RenderOutput:
        """Every pixel of one frame, row-major ([H*W, ...] tensors)."""
        w, h = scene.image_size
        o, d = frame_rays(scene.intrinsics[frame], scene.poses[frame], w, h)
        return self.render_rays(*to_tensors(o, d, self.device))


@runtime_checkable
class TrainsInSteps(Protocol):
    """A field whose training splits into a setup and steps (`VolumetricField` is one): `bench train`
    times the steps alone; a field without it is timed through `fit` (docs/extending.md#optional-capabilities)."""

    def prepare_training(self, scene: Scene, labels: np.ndarray) -> Any:
        """What `fit` sets up before its first step (training frames on the device, ...), for `train_steps`."""

    def train_steps(self, data: Any, steps: int, progress: bool = False) -> TrainStats:
        """`steps` optimisation steps on what `prepare_training` returned, continuing from the current weights."""


def fit_in_steps(field: TrainsInSteps, scene: Scene, labels: np.ndarray, steps: int, progress: bool) -> TrainStats:
    """`fit` of a field that trains in steps: its setup and `steps` steps, timed together."""
    t_start = time.perf_counter()
    stats = field.train_steps(field.prepare_training(scene, labels), steps, progress)
    stats.seconds = time.perf_counter() - t_start
    return stats


@runtime_checkable
class ExportsOnnx(Protocol):
    """A field that writes itself as ONNX for the `onnx` adapter (`export --onnx`;
    docs/extending.md#optional-capabilities)."""

    def export_onnx(self, path: Path) -> None:
        """Write the field to `path` as the `onnx` adapter reads it."""


def flag(option: str) -> str:
    """The command-line spelling of a config field: lr_decay_rate -> lr-decay-rate."""
    return option.replace("_", "-")


def check_bounds(config: FieldConfig, lowest: dict[str, tuple[float, bool]], highest: dict[str, float] | None = None) -> None:
    """One InputError naming the first option out of its bounds: `lowest` = {option: (the lowest
    value, whether the lowest itself is allowed)}, `highest` = {option: the highest allowed value}."""
    for name, (low, inclusive) in lowest.items():
        v = getattr(config, name)
        if v < low or (v == low and not inclusive):
            raise InputError(f"--model-config.{flag(name)} must be {'>=' if inclusive else '>'} {low}, got {v}")
    for name, high in (highest or {}).items():
        v = getattr(config, name)
        if v > high:
            raise InputError(f"--model-config.{flag(name)} must be <= {high}, got {v}")


def get_adapter(name: str) -> type[FieldModel]:
    """The FieldModel class registered as `name` (entry-point group `semal_plugin.adapters`)."""
    return load_plugin(ADAPTER_GROUP, name, FieldModel)


def resolve_device(name: str) -> torch.device:
    """'auto' picks CUDA when present, else the CPU; a device this machine lacks is an InputError."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise InputError(f"unknown device '{name}': {e}") from None
    present = {
        "cpu": True,
        "cuda": torch.cuda.is_available() and (device.index is None or device.index < torch.cuda.device_count()),
        "mps": getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available(),
    }.get(device.type, False)
    if not present:
        raise InputError(f"device '{name}' is not available on this machine: use --device cpu or --device auto")
    return device
