"""The `semal-data` dataparser and the adapter's model class at their first path, which ns-train
outputs' config.yml and the model configs in `nerfstudio` checkpoints name. The code is in
semal_plugin.integrations.nerfstudio."""

from .integrations.nerfstudio.dataparser import SemalDataParser, SemalDataParserConfig, semal_data  # noqa: F401
from .integrations.nerfstudio.model import SizedSemanticNerfWModel, SizedSemanticNerfWModelConfig  # noqa: F401
