"""A pure-torch multiresolution hash-grid semantic field (Instant-NGP encoding, no tiny-cuda-nn).

The network (Instant-NGP's layout, Müller et al. 2022): points normalised to the scene box -> hash
encoding (adapters/hash_encoding.py) -> density MLP (1 hidden layer) giving raw density and
`geo_features` features -> colour MLP on those features and the spherical harmonics of the view
direction (Instant-NGP's layout) -> RGB; a semantic MLP -> C logits.

Semantics need a smooth path (label propagation, measured below): with the
fine levels as input, every unlabelled cell keeps its own collision-noise value and sparse labels
barely spread. `semantic_input="smooth"` (default) feeds the semantic MLP only the
`semantic_levels` coarse levels (dense, collision-free), optionally with a low-frequency
positional encoding (`semantic_freqs`); `"plain"` feeds it the full encoding. Measured on the
built-in room at 160x120 (fast preset, seed 0, held-out mIoU): 5% of SEEDS superpixels labelled,
plain 0.367, smooth 0.470; all labels, plain 0.832, smooth 0.840 (docs/departures.md#cpu-presets).
The fast preset adds the colour-gated smoothness prior of VolumetricConfig, label propagation
through colour: 0.531 at 5%, 0.844 with all labels (docs/departures.md#sparse-labels-in-the-hash-grid).

Rendering, sampling, training, checkpoints and presets come from `VolumetricField`. Empty-space
skipping is the base's depth-guided sampling: the CPU presets place 6 samples per ray in the
occupied bands of a sensor-depth occupancy grid. Scenes without depth fall back to NeRF's
hierarchical sampling (`fallback_coarse` + `fallback_fine` samples, a fine network), or, with
`grid_source="learned"`, to 6 samples a ray in the bands of a grid learned from the field's own
density (docs/departures.md#learned-occupancy).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from semal_plugin.adapters.hash_encoding import HashEncoding
from semal_plugin.scene import Scene
from semal_plugin.field import VolumetricConfig, VolumetricField
from semal_plugin.field.base import check_bounds


@dataclass(frozen=True)
class HashGridConfig(VolumetricConfig):
    """VolumetricConfig's options and the network's; the network's defaults are Instant-NGP's."""

    # Encoding: the multiresolution hash encoding (adapters/hash_encoding.py).
    num_levels: int = 16
    """levels of the hash encoding (Instant-NGP: 16)"""
    features_per_level: int = 2
    """features a level contributes (Instant-NGP: 2)"""
    log2_table_size: int = 19
    """log2 of the rows of a hashed level's table (Instant-NGP: 19)"""
    base_resolution: int = 16
    """grid resolution of the coarsest level (Instant-NGP: 16)"""
    max_resolution: int = 2048
    """grid resolution of the finest level (Instant-NGP: 2048)"""
    box_margin: float = 0.05
    """the scene box that the encoding covers grows by this share of its size on every side"""

    # MLPs (Instant-NGP's layout).
    width: int = 64
    """width of every MLP's hidden layers (Instant-NGP: 64)"""
    geo_features: int = 15
    """features the density MLP hands the colour MLP besides density (Instant-NGP: 15)"""
    colour_layers: int = 2
    """hidden layers of the colour MLP (Instant-NGP: 2)"""
    sh_degree: int = 4
    """spherical-harmonics degree of the view direction (degree^2 coefficients); 0 = colour without view dependence (Instant-NGP: 4)"""

    # Semantic path (the module docstring: why "smooth").
    semantic_input: Literal["smooth", "plain"] = "smooth"
    """what the semantic MLP reads: "smooth" = the coarse levels (and a low-frequency encoding), "plain" = every level"""
    semantic_levels: int = 4
    """coarse levels that the smooth semantic path reads"""
    semantic_freqs: int = 0
    """positional-encoding frequencies added to the smooth semantic path (0 = none)"""
    semantic_layers: int = 2
    """hidden layers of the semantic MLP"""

    # Sampling without sensor depth: depth-guided configs fall back to NeRF's hierarchical sampling.
    fallback_coarse: int = 32
    """coarse samples a ray where a depth-guided config meets a scene without sensor depth"""
    fallback_fine: int = 32
    """fine samples a ray (and a fine network) where a depth-guided config meets a scene without sensor depth"""

    # Optimisation: Adam with Instant-NGP's betas 0.9 / 0.99 and eps 1e-15 (make_optimizer).
    table_lr_scale: float = 1.0
    """learning rate of the hash tables as a multiple of lr"""
    density_activation: Literal["relu", "softplus", "exp"] = "exp"
    """raw density to sigma: exp (Instant-NGP, clamped; this model's default), relu, softplus"""


def spherical_harmonics(d: torch.Tensor, degree: int) -> torch.Tensor:
    """Real spherical harmonics of unit vectors d [N, 3] up to `degree` bands: [N, degree^2] (1..4).

    The basis (and sign convention) of tiny-cuda-nn's SphericalHarmonics encoding.
    """
    x, y, z = d.unbind(-1)
    out = [torch.full_like(x, 0.28209479177387814)]
    if degree > 1:
        out += [-0.48860251190291987 * y, 0.48860251190291987 * z, -0.48860251190291987 * x]
    if degree > 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            1.0925484305920792 * x * y,
            -1.0925484305920792 * y * z,
            0.94617469575755997 * zz - 0.31539156525251999,
            -1.0925484305920792 * x * z,
            0.54627421529603959 * (xx - yy),
        ]
    if degree > 3:
        out += [
            0.59004358992664352 * y * (-3.0 * xx + yy),
            2.8906114426405538 * x * y * z,
            0.45704579946446572 * y * (1.0 - 5.0 * zz),
            0.3731763325901154 * z * (5.0 * zz - 3.0),
            0.45704579946446572 * x * (1.0 - 5.0 * zz),
            1.4453057213202769 * z * (xx - yy),
            0.59004358992664352 * x * (-xx + 3.0 * yy),
        ]
    return torch.stack(out[: degree * degree], -1)


def _mlp(n_in: int, width: int, hidden: int, n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(hidden):
        layers += [nn.Linear(n_in if i == 0 else width, width), nn.ReLU(inplace=True)]
    layers.append(nn.Linear(width if hidden else n_in, n_out))
    return nn.Sequential(*layers)


class HashGridNet(nn.Module):
    """The point network of the VolumetricField contract: (points [R,S,3], viewdirs [R,3]) ->
    (raw density [R,S], rgb [R,S,3], logits [R,S,C])."""

    def __init__(self, cfg: HashGridConfig, num_classes: int, bounds: torch.Tensor):
        super().__init__()
        self.cfg = cfg
        lo, hi = bounds[0].float(), bounds[1].float()
        pad = (hi - lo).clamp(min=1e-3) * cfg.box_margin
        self.register_buffer("lo", lo - pad)
        self.register_buffer("inv_size", 1.0 / (hi - lo + 2 * pad).clamp(min=1e-3))
        self.encoding = HashEncoding(
            cfg.num_levels, cfg.features_per_level, cfg.log2_table_size, cfg.base_resolution, cfg.max_resolution
        )
        enc_dim = self.encoding.output_dim
        self.density = _mlp(enc_dim, cfg.width, 1, 1 + cfg.geo_features)
        self.n_sh = cfg.sh_degree**2
        # First colour layer on cat([geo, sh(dir)]); its direction part is per ray (computed once).
        self.colour_in = nn.Linear(cfg.geo_features + self.n_sh, cfg.width)
        self.colour = _mlp(cfg.width, cfg.width, cfg.colour_layers - 1, 3)
        if cfg.semantic_input == "smooth":
            self.sem_dims = min(cfg.semantic_levels, cfg.num_levels) * cfg.features_per_level
            sem_in = self.sem_dims + 3 + 6 * cfg.semantic_freqs
        else:
            self.sem_dims = enc_dim
            sem_in = enc_dim
        self.semantic = _mlp(sem_in, cfg.width, cfg.semantic_layers, num_classes)

    def unit(self, points: torch.Tensor) -> torch.Tensor:
        """World points -> the unit cube of the (padded) scene box."""
        return (points - self.lo) * self.inv_size

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        r, s, _ = points.shape
        x = self.unit(points.reshape(-1, 3))
        enc = self.encoding(x)
        h = self.density(enc)
        raw_sigma = h[:, 0].reshape(r, s)
        wg, wd = self.colour_in.weight.split([self.cfg.geo_features, self.n_sh], 1)
        hc = F.linear(h[:, 1:], wg).reshape(r, s, -1)
        if self.n_sh:
            hc = hc + F.linear(spherical_harmonics(viewdirs, self.cfg.sh_degree), wd, self.colour_in.bias)[:, None, :]
        else:
            hc = hc + self.colour_in.bias
        rgb = torch.sigmoid(self.colour(F.relu(hc)))
        sem_in = enc[:, : self.sem_dims]
        if self.cfg.semantic_input == "smooth":
            sem_in = torch.cat([sem_in, _positional_encoding(x * 2.0 - 1.0, self.cfg.semantic_freqs)], -1)
        logits = self.semantic(sem_in).reshape(r, s, -1)
        return raw_sigma, rgb, logits

    def flops_per_sample(self) -> int:
        lin = [m for m in self.modules() if isinstance(m, nn.Linear) and m is not self.colour_in]
        return sum(2 * m.in_features * m.out_features for m in lin) + 2 * self.cfg.geo_features * self.cfg.width

    def flops_per_ray(self) -> int:
        return 2 * self.n_sh * self.cfg.width


def _positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """[x, sin(2^k pi x), cos(2^k pi x)]_k for x in [-1, 1]: the lowest band spans the whole box."""
    if n_freqs == 0:
        return x
    xf = x[:, None, :] * (torch.pi * 2.0 ** torch.arange(n_freqs, device=x.device, dtype=x.dtype))[None, :, None]
    return torch.cat([x, torch.sin(xf).flatten(1), torch.cos(xf).flatten(1)], -1)  # flatten: ONNX-traceable


# CPU departures shared by the small presets (named VolumetricConfig options; docs/departures.md#cpu-presets).
_CPU = dict(
    n_fine=0,
    sigma_noise_std=0.0,
    depth_guided=True,
    depth_weight=0.1,
    images_per_step=0,
    labelled_ray_fraction=0.25,
    chunk_samples=1 << 15,  # rendering chunks that stay in cache: ~1.5x faster on the CPU than 2^18
    flush_denormal_grads=True,  # float32 denormal gradients to 0 (docs/performance.md#what-made-training-faster)
    # Without sensor depth: NeRF's hierarchical sampling (fallback_coarse + fallback_fine), not yet
    # the learned grid, which --model-config.grid-source learned selects (docs/departures.md#learned-occupancy).
    grid_source="depth",
)


class HashGridField(VolumetricField):
    name = "hash_grid"
    config_class = HashGridConfig
    presets = {
        "tiny": HashGridConfig(
            steps=150, rays_per_step=512, n_coarse=6, num_levels=8, log2_table_size=12, max_resolution=128,
            width=32, geo_features=7, colour_layers=1, sh_degree=2, semantic_freqs=4, lr=1e-2,
            lr_decay_steps=150, semantic_weight=0.5, image_width=80, **_CPU,
        ),
        "fast": HashGridConfig(
            steps=1500, rays_per_step=2048, n_coarse=6, num_levels=12, log2_table_size=16, max_resolution=1024,
            width=64, colour_layers=2, sh_degree=4, lr=1e-2, lr_decay_steps=1500, semantic_weight=0.5,
            image_width=160, **_CPU,
            # The colour-gated smoothness prior (docs/departures.md#sparse-labels-in-the-hash-grid): at 5% of
            # superpixels 0.563 held-out mIoU over 3 seeds against 0.498 without, all labels unchanged.
            semantic_smoothness=0.25,
        ),
        # Instant-NGP sizes with NeRF sampling (64 stratified + 128 importance samples): a GPU preset.
        "paper": HashGridConfig(steps=30_000, rays_per_step=4096, lr=1e-2, lr_decay_steps=30_000, sigma_noise_std=0.0),
    }

    @classmethod
    def check_config(cls, config: HashGridConfig) -> None:
        super().check_config(config)
        check_bounds(config, {
            "num_levels": (1, True), "features_per_level": (1, True), "log2_table_size": (1, True), "base_resolution": (1, True),
            "max_resolution": (config.base_resolution, True), "box_margin": (0, True), "width": (1, True), "geo_features": (0, True),
            "colour_layers": (1, True), "sh_degree": (0, True), "semantic_levels": (1, True), "semantic_freqs": (0, True),
            "semantic_layers": (1, True), "fallback_coarse": (1, True), "fallback_fine": (0, True), "table_lr_scale": (0, False),
        }, {"log2_table_size": 30, "sh_degree": 4, "semantic_levels": config.num_levels})  # int32 indices; SH up to degree 4

    @classmethod
    def create(cls, scene: Scene, config: HashGridConfig, device: torch.device, seed: int) -> "HashGridField":
        if config.depth_guided and scene.depths is None and config.grid_source != "learned":
            config = replace(
                config, depth_guided=False, depth_weight=0.0, n_coarse=config.fallback_coarse, n_fine=config.fallback_fine
            )
        return super().create(scene, config, device, seed)

    def build_network(self) -> nn.Module:
        return HashGridNet(self.config, self.num_classes, self.bounds)

    def make_optimizer(self, params: list[nn.Parameter]) -> torch.optim.Optimizer:
        """Adam with Instant-NGP's betas/eps; the tables in their own group (lr_scale), fused where
        torch supports it (one kernel for the big dense table update)."""
        tables = [n.encoding.table for n in self.networks.values()]
        ids = {id(t) for t in tables}
        rest = [p for p in params if id(p) not in ids]
        groups = [
            {"params": tables, "lr_scale": self.config.table_lr_scale},
            {"params": rest, "lr_scale": 1.0},
        ]
        kw = dict(lr=self.config.lr, betas=(0.9, 0.99), eps=1e-15)
        try:
            return torch.optim.Adam(groups, fused=True, **kw)
        except (RuntimeError, TypeError):  # no fused kernel for this device / torch
            return torch.optim.Adam(groups, foreach=True, **kw)
