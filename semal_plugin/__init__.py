"""semal-plugin: active learning for semantically-aware neural radiance fields.

The extension API, what a third-party adapter or strategy may import from here (README, "Writing an
adapter"); everything else is internal and may change:

- fields: `FieldModel`, `FieldConfig`, `RenderOutput`, `TrainStats`, and for point networks with
  volume rendering `VolumetricField`, `VolumetricConfig` (and the inference-only
  `VolumetricRenderer`);
- strategies: `Strategy` and the `PoolStats` (and `ViewStats`) it selects from;
- scenes: `Scene`, and `InputError` for one-sentence errors about bad input.

Names load on first use, so `import semal_plugin` stays cheap.
"""

from importlib import import_module

__version__ = "0.1.0"

_API = {
    "FieldModel": "semal_plugin.field",
    "FieldConfig": "semal_plugin.field",
    "RenderOutput": "semal_plugin.field",
    "TrainStats": "semal_plugin.field",
    "VolumetricConfig": "semal_plugin.field",
    "VolumetricField": "semal_plugin.field",
    "VolumetricRenderer": "semal_plugin.field",
    "Strategy": "semal_plugin.strategies.base",
    "PoolStats": "semal_plugin.loop.stats",
    "ViewStats": "semal_plugin.loop.stats",
    "Scene": "semal_plugin.scene",
    "InputError": "semal_plugin.errors",
}
__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        return getattr(import_module(_API[name]), name)
    raise AttributeError(f"module 'semal_plugin' has no attribute {name!r}")
