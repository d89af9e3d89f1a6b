"""The seam of semal-plugin: the abstract `FieldModel`, its `RenderOutput`, and the adapter registry.

Adapters know radiance fields and nothing else: they see a `Scene` and per-frame label maps
(-1 = not labelled), never regions, strategies or budgets (../shared/DESIGN.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from .errors import InputError
from .rays import frame_rays, pixel_rays, to_tensors
from .scene import Scene

ADAPTER_GROUP = "semal_plugin.adapters"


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
    presets: ClassVar[tuple[str, ...]] = ("tiny", "fast", "paper")
    trainable: ClassVar[bool] = True  # False: renders a field trained elsewhere (e.g. `onnx`); `run` refuses it

    @classmethod
    @abstractmethod
    def create(cls, scene: Scene, preset: str, device: torch.device, seed: int) -> "FieldModel":
        """An untrained field for this scene (its classes and bounds), configured by a named preset."""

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


def available_adapters() -> dict[str, object]:
    """Adapter name -> entry point, from the `semal_plugin.adapters` group (built-ins included)."""
    return {ep.name: ep for ep in entry_points(group=ADAPTER_GROUP)}


def get_adapter(name: str) -> type[FieldModel]:
    eps = available_adapters()
    if name not in eps:
        raise InputError(f"unknown model '{name}': available are {', '.join(sorted(eps)) or 'none'}")
    cls = eps[name].load()
    if not (isinstance(cls, type) and issubclass(cls, FieldModel)):
        raise InputError(f"entry point '{name}' in group {ADAPTER_GROUP} is not a FieldModel subclass")
    return cls


def resolve_device(name: str) -> torch.device:
    """'auto' picks CUDA when present, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(name)
    except RuntimeError as e:
        raise InputError(f"unknown device '{name}': {e}") from None
