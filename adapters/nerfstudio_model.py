"""Moved to semal_plugin.integrations.nerfstudio.loading; these names stay importable from here."""

from semal_plugin.integrations.nerfstudio.loading import (  # noqa: F401
    ConfigLoader,
    LoadedOutput,
    build_model,
    checkpoint_globals,
    checkpoints,
    load_output,
    ns_model_config,
    read_trainer_config,
    require_nerfstudio,
    scene_columns,
    without_lpips,
)
