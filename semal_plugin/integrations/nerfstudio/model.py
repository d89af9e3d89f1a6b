"""The `nerfstudio` adapter's model: nerfstudio's semantic-nerfw with proposal networks of the size
its config says. Importing this module imports nerfstudio.

semantic-nerfw builds its proposal networks at HashMLPDensityField's defaults whatever its config
says (8 levels of 2^18 entries each, ~8.4M parameters, whose gradient zeroing and Adam updates took
~75% of a CPU training step of the tiny preset, measured with torch.profiler).
`SizedSemanticNerfWModel` builds them from the `proposal_net_args_list` it inherits from nerfacto's
config; with those defaults as the list it is semantic-nerfw.

It builds no LPIPS (.lpips: its weights would be downloaded), so `ns-train semal-nerf` (.method)
runs without a network; its evaluation reports PSNR and SSIM, without LPIPS.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Tuple, Type

import torch

from nerfstudio.field_components.spatial_distortions import SceneContraction
from nerfstudio.fields.density_fields import HashMLPDensityField
from nerfstudio.models.semantic_nerfw import SemanticNerfWModel, SemanticNerfWModelConfig
from torch import nn

from .lpips import NotComputed, without_lpips


@dataclass
class SizedSemanticNerfWModelConfig(SemanticNerfWModelConfig):
    """semantic-nerfw with proposal networks of `proposal_net_args_list` (module docstring)."""

    _target: Type = field(default_factory=lambda: SizedSemanticNerfWModel)


class SizedSemanticNerfWModel(SemanticNerfWModel):
    config: SizedSemanticNerfWModelConfig

    def populate_modules(self):
        with without_lpips():
            super().populate_modules()
        contraction = SceneContraction(order=float("inf"))
        n = self.config.num_proposal_iterations
        args = self.config.proposal_net_args_list
        nets = [HashMLPDensityField(self.scene_box.aabb, spatial_distortion=contraction, **args[min(i, len(args) - 1)])
                for i in range(1 if self.config.use_same_proposal_network else n)]
        self.proposal_networks = nn.ModuleList(nets)
        self.density_fns = [nets[min(i, len(nets) - 1)].density_fn for i in range(n)]

    def get_image_metrics_and_images(self, outputs: Dict[str, torch.Tensor], batch: Dict[str, torch.Tensor]) -> Tuple[Dict[str, float], Dict[str, torch.Tensor]]:
        """semantic-nerfw's evaluation images and metrics, LPIPS left out (module docstring)."""
        left_out, self.lpips = self.lpips, NotComputed()
        try:
            metrics, images = super().get_image_metrics_and_images(outputs, batch)
        finally:
            self.lpips = left_out
        metrics.pop("lpips", None)
        return metrics, images
