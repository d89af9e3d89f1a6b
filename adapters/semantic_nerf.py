"""Semantic-NeRF (Zhi et al. 2021), the field trained in the paper (Sec. III-B, IV-B).

`paper` is the reference model exactly: positional encodings of 10 (xyz / scene scale 10) and 4
(view direction) frequencies, an 8x256 ReLU trunk with the input re-concatenated after layer
index 4, density 256->1, feature 256->256 (linear) + view encoding -> 128 ReLU -> RGB (sigmoid),
a view-independent semantic head 256->128 ReLU -> C from the trunk, identical separate coarse
and fine networks, 64 stratified + 128 importance samples, sigma noise std 1, loss
MSE_c + MSE_f + 0.04 (CE_c + CE_f), Adam 5e-4 decayed by 0.1^(step/250000), 1024 rays a step from
one random image, 100k steps at 320x240 (a GPU run).

`fast` and `tiny` are the CPU presets: a smaller network of the same encoding (no skip), one
network with samples placed only in the first two occupied runs of a sensor-depth occupancy grid
(`depth_guided`; without sensor depth, a grid learned from the field's density,
docs/departures.md#learned-occupancy), an L1 depth loss, softplus density, rays from all training images with half of
each batch drawn class-uniformly from labelled pixels, bf16 matmuls only where they are native
(AMX; `mixed_precision="auto"`). Each departure is a named VolumetricConfig option
(docs/departures.md#cpu-presets). Engineering options that do not change what is computed beyond
float32 rounding: rendering chunks that stay in cache, denormal gradients flushed to zero.

Two networks with the same parameters: `SemanticNeRFNet` computes the MLP as the paper describes
it, to read; `FusedSemanticNeRFNet`, what the field runs, computes the same outputs and gradients
(to float32 rounding; tests/adapters/test_semantic_nerf.py) in fewer, larger GEMMs. Both keep the
reference implementation's layer names and layouts, so checkpoints hold the reference's weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from semal_plugin.errors import InputError
from semal_plugin.field import VolumetricConfig, VolumetricField
from semal_plugin.field.base import check_bounds
from semal_plugin.field.performance import linear


@dataclass(frozen=True)
class SemanticNeRFConfig(VolumetricConfig):
    """VolumetricConfig's options and the network's; the defaults are the paper's."""

    # Network: Semantic-NeRF's MLP (SemanticNeRFNet).
    pos_freqs: int = 10
    """frequencies of the positional encoding of xyz: 3 + 6 x pos_freqs input dims (the paper: 10, 63 dims)"""
    dir_freqs: int = 4
    """frequencies of the positional encoding of the view direction: 3 + 6 x dir_freqs dims (the paper: 4, 27 dims)"""
    scene_scale: float = 10.0
    """xyz is divided by this before encoding (the paper's reference implementation: 10)"""
    depth: int = 8
    """linear layers of the trunk (the paper: 8)"""
    width: int = 256
    """width of the trunk's layers and of the feature layer (the paper: 256)"""
    skips: tuple[int, ...] = (4,)
    """trunk layer indices after which the encoded input is re-concatenated (the paper: 4)"""
    rgb_width: int = 128
    """hidden width of the view branch: (width + direction encoding) -> rgb_width -> 3 (the paper: 128)"""
    semantic_width: int = 128
    """hidden width of the semantic head: width -> semantic_width -> C (the paper: 128)"""

    # Performance: the trunk's, heads' and view branch's weight gradients in CPU training as one GEMM
    # per thread over blocks of rows, summed (performance.linear; the same values to float32
    # rounding). On the 2-core CPU: ~4% of a `fast` fp32 step and 8-17% in bf16, but 13-17% slower
    # at `paper`'s 256 widths (docs/performance.md#where-a-training-step-goes), so only `fast`
    # turns it on.
    split_k: bool = False
    """CPU training: each GEMM's weight gradient as one GEMM per intra-op thread over blocks of rows, summed (the same values; the paper preset: off)"""


def positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """NeRF's positional encoding of x [M, 3]: [x, sin(2^0 x), cos(2^0 x), ..., sin(2^(L-1) x),
    cos(2^(L-1) x)], [M, 3 + 6L]."""
    out = [x]
    for k in range(n_freqs):
        out += [torch.sin(x * 2.0**k), torch.cos(x * 2.0**k)]
    return torch.cat(out, -1)


class SemanticNeRFNet(nn.Module):
    """One Semantic-NeRF MLP (coarse or fine), as the paper describes it; the layer names are the
    reference implementation's. Its forward is the reference computation, kept to read and to test
    `FusedSemanticNeRFNet` (what the field runs) against."""

    def __init__(self, cfg: SemanticNeRFConfig, num_classes: int):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.in_pts = 3 + 6 * cfg.pos_freqs
        self.in_dir = 3 + 6 * cfg.dir_freqs
        layers = [nn.Linear(self.in_pts, w)]
        for i in range(1, cfg.depth):
            layers.append(nn.Linear(w + (self.in_pts if i - 1 in cfg.skips else 0), w))
        self.pts_linears = nn.ModuleList(layers)  # the trunk
        self.alpha_linear = nn.Linear(w, 1)  # density head
        self.feature_linear = nn.Linear(w, w)  # feature, which the view branch reads
        self.views_linear = nn.Linear(w + self.in_dir, cfg.rgb_width)  # view branch
        self.rgb_linear = nn.Linear(cfg.rgb_width, 3)
        self.semantic_linear = nn.Sequential(  # semantic head: from the trunk, view-independent
            nn.Linear(w, cfg.semantic_width), nn.ReLU(inplace=True), nn.Linear(cfg.semantic_width, num_classes)
        )

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        """(points [R, S, 3], viewdirs [R, 3]) -> (raw density [R, S], rgb [R, S, 3], logits [R, S, C])."""
        r, s, _ = points.shape
        x = positional_encoding(points.reshape(-1, 3) / self.cfg.scene_scale, self.cfg.pos_freqs)
        h = x
        for i, layer in enumerate(self.pts_linears):
            h = F.relu(layer(h))
            if i in self.cfg.skips:
                h = torch.cat([x, h], -1)
        sigma = self.alpha_linear(h)
        d = positional_encoding(viewdirs, self.cfg.dir_freqs).repeat_interleave(s, 0)  # each sample's ray
        hv = F.relu(self.views_linear(torch.cat([self.feature_linear(h), d], -1)))
        rgb = torch.sigmoid(self.rgb_linear(hv))
        logits = self.semantic_linear(h)
        return sigma.reshape(r, s), rgb.reshape(r, s, 3), logits.reshape(r, s, -1)


# ----- the fused network: the same function in fewer, larger GEMMs (speed only) -----------------
def _frequency_matrix(n_freqs: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """[3, 3L] with 2^k at (j, 3k + j), zeros elsewhere: x @ it is [2^k x_j], band by band."""
    freqs = 2.0 ** torch.arange(n_freqs, device=device, dtype=dtype)
    return (torch.eye(3, device=device, dtype=dtype)[:, None, :] * freqs[None, :, None]).reshape(3, 3 * n_freqs)


def band_major_columns(n_freqs: int) -> list[int]:
    """Where each column of the band-major embedding [x, sin(2^k x_j) for all (k, j), cos(2^k x_j)
    for all (k, j)] sits in NeRF's [x, sin(2^0 x), cos(2^0 x), ..., sin(2^(L-1) x), cos(2^(L-1) x)]."""
    sin = [3 + 6 * k + j for k in range(n_freqs) for j in range(3)]
    return [0, 1, 2, *sin, *(c + 3 for c in sin)]


def padded_width(n_freqs: int) -> int:
    """The band-major embedding's width: NeRF's 3 + 6L, padded with zero columns to a multiple of 8."""
    return -(-(3 + 6 * n_freqs) // 8) * 8


def band_major_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """NeRF's positional encoding, its columns in band-major order (band_major_columns) and zero
    columns up to padded_width: sin and cos each over one contiguous block, which compiled CPU code
    vectorises (NeRF's interleaved order measured ~5x slower there, ~7% of a fast-preset step), and
    a GEMM width of a multiple of 8. The products 2^k x_j come from one [M, 3] x [3, 3L] matmul with
    powers of two and zeros: each entry is one exact product plus exact zeros, the same bits as the
    broadcast product x * 2^k (finite x). Never under autocast: bf16 would round x."""
    with torch.autocast(x.device.type, enabled=False):
        xf = x @ _frequency_matrix(n_freqs, x.device, x.dtype)  # [M, 3L], column 3k + j = 2^k x_j
    pad = x.new_zeros(x.shape[0], padded_width(n_freqs) - 3 - 6 * n_freqs)
    return torch.cat([x, torch.sin(xf), torch.cos(xf), pad], -1)


def band_major_weight(weight: torch.Tensor, columns: torch.Tensor, width: int) -> torch.Tensor:
    """The first columns of a layer's weight, which read NeRF's embedding, reordered by
    `columns` and zero-padded to `width`, so that it reads band_major_encoding instead: the same
    layer, with its parameters kept in NeRF's layout (checkpoints, the reference's weights)."""
    n = columns.numel()
    pad = weight.new_zeros(weight.shape[0], width - n)
    return torch.cat([weight[:, :n].index_select(1, columns), pad, weight[:, n:]], 1)


class FusedSemanticNeRFNet(SemanticNeRFNet):
    """SemanticNeRFNet's parameters and function, computed for speed (docs/performance.md#what-made-training-faster):

    - the embeddings band-major (band_major_encoding), read through reordered weight columns;
    - the three layers that read the trunk's output (density, feature, semantic hidden) stacked
      into one GEMM;
    - the view branch's direction part computed once per ray and broadcast over its samples;
    - with split_k, each GEMM's weight gradient one GEMM per intra-op thread (performance.linear).
    """

    def __init__(self, cfg: SemanticNeRFConfig, num_classes: int):
        super().__init__(cfg, num_classes)
        # Not persistent: the state_dict is SemanticNeRFNet's.
        self.register_buffer("pts_columns", torch.tensor(band_major_columns(cfg.pos_freqs)), persistent=False)
        self.register_buffer("dir_columns", torch.tensor(band_major_columns(cfg.dir_freqs)), persistent=False)
        # split_k: one block of rows per intra-op thread, as many as when the network is built (a
        # constant to torch.compile; under other threads the values are the same).
        self.gemm_blocks = torch.get_num_threads() if cfg.split_k else 1

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        r, s, _ = points.shape
        x = band_major_encoding(points.reshape(-1, 3) / self.cfg.scene_scale, self.cfg.pos_freqs)
        h = x
        for i, layer in enumerate(self.pts_linears):
            reads_x = i == 0 or i - 1 in self.cfg.skips  # its first in_pts columns read the embedding
            weight = band_major_weight(layer.weight, self.pts_columns, x.shape[1]) if reads_x else layer.weight
            h = F.relu(linear(h, weight, layer.bias, self.gemm_blocks), inplace=True)
            if i in self.cfg.skips:
                h = torch.cat([x, h], -1)
        heads = (self.alpha_linear, self.feature_linear, self.semantic_linear[0])
        z = linear(h, torch.cat([m.weight for m in heads]), torch.cat([m.bias for m in heads]), self.gemm_blocks)
        sigma, feature, sem = z.split([1, self.cfg.width, self.cfg.semantic_width], 1)  # one backward cat
        sigma = sigma.reshape(r, s)
        logits = self.semantic_linear[2](F.relu(sem)).reshape(r, s, -1)
        # views_linear on cat([feature, enc(dir)]): the direction part, per ray, added to each sample's.
        wf, wd = self.views_linear.weight.split([self.cfg.width, self.in_dir], 1)
        d = band_major_encoding(viewdirs, self.cfg.dir_freqs)
        per_ray = F.linear(d, band_major_weight(wd, self.dir_columns, d.shape[1]), self.views_linear.bias)
        hv = linear(feature, wf, blocks=self.gemm_blocks).reshape(r, s, -1)
        hv = F.relu(hv.add_(per_ray[:, None, :]), inplace=True)
        rgb = torch.sigmoid(self.rgb_linear(hv))
        return sigma, rgb, logits

    def flops_per_sample(self) -> int:
        """Forward FLOPs per sample (2*in*out per linear layer), without the per-ray direction part."""
        return 2 * sum(
            m.in_features * m.out_features for m in self.modules() if isinstance(m, nn.Linear) and m is not self.views_linear
        ) + 2 * self.cfg.width * self.cfg.rgb_width

    def flops_per_ray(self) -> int:
        return 2 * self.in_dir * self.cfg.rgb_width


# CPU departures shared by the small presets (see the module docstring), measured on the built-in
# room (bench train, docs/departures.md#cpu-presets): samples only in the first two
# occupied runs of an undilated 128^3 sensor-depth grid, one network, softplus density without
# noise, an L1 depth loss, rays from every training image with half of each batch drawn
# class-uniformly from the labelled pixels (rare classes otherwise starve under fixed-step
# training), a 20x higher learning rate decayed 10x over the (short) run, and
# bfloat16 matmuls where the hardware has them.
_CPU = dict(
    n_fine=0,
    sigma_noise_std=0.0,
    density_activation="softplus",  # ReLU density can start (seed-dependent) and stay dead without noise
    depth_guided=True,
    grid_dilation=0,
    grid_runs=2,
    depth_weight=0.1,
    images_per_step=0,
    labelled_ray_fraction=0.5,
    class_balanced=True,
    lr=1e-2,
    skips=(),
    mixed_precision="auto",  # bf16 matmuls where native (AMX): 4-6x the fp32 rate; same mIoU on the room
    # Rendering chunks of 2^15 samples keep a layer's activations in cache: 1.25x (2 threads) to
    # 1.5x (1 thread) the fp32 rays/s of 2^18 on the 2-core CPU, 1.4x in bf16 (`bench render
    # --model-config.chunk-samples 262144` against the default; docs/performance.md#what-made-training-faster).
    chunk_samples=1 << 15,
    # Denormal gradients to 0 (cross-entropy underflow on confident logits): 5-9% of the fp32
    # training rate once the field has trained a few hundred steps (VolumetricConfig;
    # docs/performance.md#what-made-training-faster).
    flush_denormal_grads=True,
    # Without sensor depth (grid_source auto): the learned grid (docs/departures.md#learned-occupancy),
    # updated every 100 steps (Instant-NGP: 16; each update evaluates half the visible cells, which
    # on the CPU costs tens of steps), occupied where a voxel's length of ray is 10% opaque
    # (Instant-NGP: 1% of its much shorter step; measured: 0.528 held-out mIoU at 0.1 against
    # 0.467 at 0.01 and 0.430 for stratified samples, fast, seed 0).
    grid_update_every=100,
    grid_opacity=0.1,
)


class SemanticNeRF(VolumetricField):
    name = "semantic_nerf"
    config_class = SemanticNeRFConfig
    presets = {
        # A test-sized field: seconds on one core at 80x60; a coarser, dilated grid because so few
        # depth pixels leave holes in a fine one.
        "tiny": SemanticNeRFConfig(
            **_CPU | dict(grid_resolution=64, grid_dilation=1, grid_warmup=50, grid_update_every=25),
            steps=200, rays_per_step=512, n_coarse=6, depth=3, width=48, rgb_width=16, semantic_width=32,
            lr_decay_steps=200, image_width=80,
        ),
        # The product's default job: ~30 training frames at 160x120, well under a minute a round.
        # 6 samples a ray (8 before: the same round-0 mIoU over seeds 0-2, 0.556 against
        # 0.554, at 3/4 of the network evaluations; docs/departures.md#cpu-presets).
        # Training chunks under torch.compile: fused element-wise kernels around the GEMMs, 1.3x
        # the eager fp32 rate (docs/performance.md#what-made-training-faster); eager with a warning where
        # this machine cannot compile. `tiny` stays eager: a test's few steps would not repay it.
        "fast": SemanticNeRFConfig(
            **_CPU, steps=1500, n_coarse=6, depth=4, width=64, rgb_width=32, semantic_width=32,
            lr_decay_steps=1500, image_width=160, compile=True, split_k=True,
        ),
        "paper": SemanticNeRFConfig(),
    }

    @classmethod
    def check_config(cls, config: SemanticNeRFConfig) -> None:
        super().check_config(config)
        check_bounds(config, {"pos_freqs": (0, True), "dir_freqs": (0, True), "scene_scale": (0, False), "depth": (1, True),
                              "width": (1, True), "rgb_width": (1, True), "semantic_width": (1, True)})
        for s in config.skips:  # the encoded input joins the layer after the skip: layer s + 1 must exist
            if not 0 <= s <= config.depth - 2:
                raise InputError(f"--model-config.skips must name trunk layers 0..{config.depth - 2} of a "
                                 f"--model-config.depth {config.depth} trunk, got {s} (skips are {config.skips})")

    def build_network(self) -> nn.Module:
        return FusedSemanticNeRFNet(self.config, self.num_classes)
