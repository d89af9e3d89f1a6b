"""The `nerfstudio` adapter's first path, which entry points installed from an earlier checkout
(and imports) may still name: the classes of semal_plugin.integrations.nerfstudio.field."""

from semal_plugin.integrations.nerfstudio.field import FORMAT, IGNORE, NerfstudioConfig, NerfstudioField  # noqa: F401
