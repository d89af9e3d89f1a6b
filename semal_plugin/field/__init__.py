"""The field seam: `FieldModel` (what strategies and the loop see of a radiance field), its config
and presets, the adapter lookup, and `VolumetricField`, the trainable point network + volume
rendering that the built-in adapters share (renderer, trainer, checkpoint + ONNX)."""

from .base import FieldConfig, FieldModel, RenderOutput, TrainStats, get_adapter, resolve_device
from .renderer import VolumetricConfig, VolumetricRenderer
from .volumetric import VolumetricField

__all__ = [
    "FieldConfig",
    "FieldModel",
    "RenderOutput",
    "TrainStats",
    "VolumetricConfig",
    "VolumetricField",
    "VolumetricRenderer",
    "get_adapter",
    "resolve_device",
]
