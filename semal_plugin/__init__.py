"""semal-plugin: active learning for semantically-aware neural radiance fields.

The extension API, what a third-party adapter or strategy may import from here
(docs/extending.md#the-fieldmodel-contract); everything else is internal and may change:

- fields: `FieldModel`, `FieldConfig`, `RenderOutput`, `TrainStats`, and for point networks with
  volume rendering `VolumetricField`, `VolumetricConfig` (and the inference-only
  `VolumetricRenderer`); the optional capabilities a field declares by having their methods,
  `TrainsInSteps` and `ExportsOnnx` (runtime-checkable protocols,
  docs/extending.md#optional-capabilities);
- rays: `pixel_rays` and `frame_rays`, a camera's rays with unit camera-z directions (a ray
  parameter t is z-depth);
- strategies: `Strategy` and the `PoolStats` (and `ViewStats`) it selects from, with the helpers
  `unlabelled_budget` (the ids to choose from and how many) and `require` (a declared need, checked)
  (docs/extending.md#writing-a-strategy);
- scenes: `Scene` (with `Scene.bounds()`, the world box a field is built in), and `InputError`
  for one-sentence errors about bad input.

The contract suite is `semal_plugin.testing` (`check_adapter`, `check_strategy`;
docs/extending.md#checking-a-plugin). Names load on first use, so `import semal_plugin` stays cheap.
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
    "TrainsInSteps": "semal_plugin.field.base",
    "ExportsOnnx": "semal_plugin.field.base",
    "pixel_rays": "semal_plugin.geometry.rays",
    "frame_rays": "semal_plugin.geometry.rays",
    "Strategy": "semal_plugin.strategies.base",
    "require": "semal_plugin.strategies.greedy",
    "unlabelled_budget": "semal_plugin.strategies.greedy",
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
