"""What a training step of a `VolumetricField` minimises. Semantic-NeRF's loss (Zhi et al. 2021,
trained as in the paper's Sec. IV-B): for every pass (coarse, then fine), the photometric MSE over
all rays plus `semantic_weight` x the cross-entropy over labelled rays. The CPU presets add an L1
depth loss (docs/departures.md#cpu-presets), the hash grid's `fast` the colour-gated smoothness
prior (docs/departures.md#sparse-labels-in-the-hash-grid).

`chunk_loss` is the loss of one chunk of a step's rays, a pure function of its tensors: the eager
step calls it chunk by chunk, and the compiled steps (field/compiled.py) trace it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

if TYPE_CHECKING:
    from .volumetric import VolumetricField


def chunk_loss(
    field: "VolumetricField", origins, dirs, band, draws: dict, rgb, labels, depth, counts: tuple
) -> torch.Tensor:
    """The loss of one chunk of a step's rays (their passes given the pre-drawn random numbers
    `draws`), normalised by whole-batch counts (rays, labelled rays, rays with depth), so that
    chunk losses add up to the batch loss. A pure function of its tensors: the compiled step."""
    cfg = field.config
    n_rays, n_lab, n_depth = counts
    loss = torch.zeros((), device=rgb.device)
    passes = field.passes(origins, dirs, train=True, band=band, draws=draws)
    for net, p in zip(field.networks.values(), passes):  # the coarse pass, then the fine one
        loss = loss + F.mse_loss(p["rgb"], rgb, reduction="sum") / (3 * n_rays)
        if cfg.semantic_weight > 0:
            ce = F.cross_entropy(p["logits"], labels, ignore_index=-1, reduction="sum") / n_lab
            loss = loss + cfg.semantic_weight * ce
        if cfg.depth_weight > 0 and depth is not None:
            err = (p["depth"] - depth).abs() * (depth > 0)
            loss = loss + cfg.depth_weight * err.sum() / n_depth
        if cfg.semantic_smoothness > 0:
            s = semantic_smoothness(field, net, origins, dirs, p["depth"], draws["smoothness_jitter"], labels < 0)
            loss = loss + cfg.semantic_smoothness * s / n_rays
    return loss


def semantic_smoothness(field: "VolumetricField", net, origins, dirs, depth, jitter, unlabelled) -> torch.Tensor:
    """sum_r g_r |p(x_r) - p(x_r + e_r)|^2 over the rays of unlabelled pixels (`unlabelled` [R]
    bool): the colour-gated smoothness prior of VolumetricConfig.semantic_smoothness, both points in
    one network call."""
    x = origins + depth.detach()[:, None] * dirs
    _, rgb, logits = field.evaluate_points(net, torch.stack([x, x + jitter], 1), dirs / dirs.norm(dim=-1, keepdim=True))
    prob = F.softmax(logits, -1)
    gate = torch.exp(-(rgb[:, 0] - rgb[:, 1]).detach().pow(2).sum(-1) / field.config.smoothness_colour_tau)
    return (gate * unlabelled * (prob[:, 0] - prob[:, 1]).pow(2).sum(-1)).sum()


def batch_counts(labels: torch.Tensor, depth: torch.Tensor | None) -> tuple:
    """A batch's (rays, labelled rays, rays with depth), each at least 1: chunk_loss's normalisers."""
    return (
        len(labels),
        (labels >= 0).sum().clamp(min=1),
        (depth > 0).sum().clamp(min=1) if depth is not None else 1,
    )
