"""The `semal-data` dataparser and the adapter's model class at their first path, which ns-train
outputs' config.yml, the model configs in `nerfstudio` checkpoints and entry points installed from
an earlier checkout name. The code is in semal_plugin.integrations.nerfstudio."""

from .integrations.nerfstudio.dataparser import SemalDataParser, SemalDataParserConfig, pool_scene, semal_data, write_frames  # noqa: F401
from .integrations.nerfstudio.frame import CV_TO_GL, UNLABELLED, class_colours, nerfstudio_cameras, nerfstudio_frame  # noqa: F401
from .integrations.nerfstudio.model import SizedSemanticNerfWModel, SizedSemanticNerfWModelConfig  # noqa: F401
