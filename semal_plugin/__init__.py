"""semal-plugin: active learning for semantically-aware neural radiance fields."""

__version__ = "0.1.0"
