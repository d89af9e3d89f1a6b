"""`tiny_field`: a small trainable semantic field written only against semal-plugin's extension API.

A Fourier-feature MLP over points normalised to the scene box; volume rendering, training,
checkpoints and ONNX export are inherited from `semal_plugin.VolumetricField`. Its one preset is
`mini` (it declares its own presets; there is no tiny/fast/paper here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from semal_plugin import VolumetricConfig, VolumetricField


@dataclass(frozen=True)
class TinyFieldConfig(VolumetricConfig):
    hidden: int = 32
    """width of the MLP's hidden layers"""
    freqs: int = 4
    """Fourier frequencies per axis of the normalised point"""


class TinyNet(nn.Module):
    def __init__(self, cfg: TinyFieldConfig, num_classes: int, bounds: torch.Tensor):
        super().__init__()
        lo, hi = bounds[0], bounds[1]
        self.register_buffer("centre", (lo + hi) / 2)
        self.register_buffer("extent", ((hi - lo) / 2).clamp(min=1e-3))
        self.register_buffer("bands", math.pi * 2.0 ** torch.arange(cfg.freqs, dtype=torch.float32))
        d_in = 3 + 6 * cfg.freqs
        self.trunk = nn.Sequential(nn.Linear(d_in, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU())
        self.sigma = nn.Linear(cfg.hidden, 1)
        self.rgb = nn.Linear(cfg.hidden + 3, 3)
        self.semantic = nn.Linear(cfg.hidden, num_classes)

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        r, s, _ = points.shape
        x = ((points - self.centre) / self.extent).reshape(-1, 3)
        xf = (x[:, :, None] * self.bands).flatten(1)
        h = self.trunk(torch.cat([x, torch.sin(xf), torch.cos(xf)], -1))
        d = viewdirs[:, None, :].expand(r, s, 3).reshape(-1, 3)
        rgb = torch.sigmoid(self.rgb(torch.cat([h, d], -1)))
        return self.sigma(h).reshape(r, s), rgb.reshape(r, s, 3), self.semantic(h).reshape(r, s, -1)


class TinyField(VolumetricField):
    name = "tiny_field"
    config_class = TinyFieldConfig
    presets = {
        "mini": TinyFieldConfig(
            steps=80, rays_per_step=256, n_coarse=6, n_fine=0, sigma_noise_std=0.0, density_activation="softplus",
            depth_guided=True, grid_resolution=48, depth_weight=0.1, images_per_step=0, labelled_ray_fraction=0.5,
            lr=1e-2, lr_decay_steps=80, semantic_weight=0.5, image_width=64,
        ),
    }

    def build_network(self) -> nn.Module:
        return TinyNet(self.config, self.num_classes, self.bounds)
