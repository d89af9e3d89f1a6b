"""The colour-gated semantic smoothness prior (VolumetricConfig.semantic_smoothness, ours):
known answers on a network whose outputs are known functions of the point, and its place in the loss."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch import nn

from semal_plugin.adapters.hash_grid import HashGridField
from semal_plugin.field import losses
from semal_plugin.scene import load_scene

CPU = torch.device("cpu")


class KnownNet(nn.Module):
    """logits [x, 0] and rgb [y, 0, 0] at a point (x, y, z); density 0."""

    def forward(self, pts, viewdirs):
        x, y = pts[..., 0], pts[..., 1]
        return torch.zeros_like(x), torch.stack([y, 0 * y, 0 * y], -1), torch.stack([x, 0 * x], -1)


@pytest.fixture(scope="module")
def scene(tiny_scene_dir):
    return load_scene("replica", tiny_scene_dir)


def _field(scene, **options):
    cfg = dataclasses.replace(HashGridField.preset("tiny"), **options)
    return HashGridField.create(scene, cfg, CPU, seed=0)


def test_known_answer_on_known_functions_of_the_point(scene):
    tau = 0.5
    field = _field(scene, semantic_smoothness=1.0, smoothness_colour_tau=tau)
    origins = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    dirs = torch.tensor([[0.0, 0.0, 2.0], [1.0, 0.0, 0.0]])  # not unit: the surface point is o + depth * d
    depth = torch.tensor([1.0, 0.5])
    jitter = torch.tensor([[0.3, 0.4, 0.0], [-1.0, 0.0, 7.0]])
    both = torch.tensor([True, True])
    got = losses.semantic_smoothness(field, KnownNet(), origins, dirs, depth, jitter, both)
    per_ray = []
    for o, d, t, e in zip(origins, dirs, depth, jitter):
        a, b = o + t * d, o + t * d + e
        pa, pb = torch.softmax(torch.stack([a[0], 0 * a[0]]), 0), torch.softmax(torch.stack([b[0], 0 * b[0]]), 0)
        per_ray.append(math.exp(-float(a[1] - b[1]) ** 2 / tau) * float(((pa - pb) ** 2).sum()))
    assert got.item() == pytest.approx(sum(per_ray), rel=1e-6) and min(per_ray) > 0
    # Labelled rays have the cross-entropy instead: only the unlabelled ones count.
    first = losses.semantic_smoothness(field, KnownNet(), origins, dirs, depth, jitter, torch.tensor([True, False]))
    assert first.item() == pytest.approx(per_ray[0], rel=1e-6)
    # Points of the same class distribution cost nothing; the colour gate closes across colour edges.
    along_z = torch.tensor([[0.0, 0.0, 5.0], [0.0, 0.0, -3.0]])
    assert losses.semantic_smoothness(field, KnownNet(), origins, dirs, depth, along_z, both).item() == 0.0
    across_colour = torch.tensor([[0.3, 30.0, 0.0], [-1.0, 30.0, 0.0]])
    assert losses.semantic_smoothness(field, KnownNet(), origins, dirs, depth, across_colour, both).item() < 1e-30


def test_prior_adds_to_the_loss_and_reaches_the_semantic_head(scene):
    field = _field(scene, semantic_smoothness=1.0)
    labels = scene.labels[scene.train_ids].copy()
    labels[:, ::2] = -1  # half of the rows unlabelled: the prior's rays
    data = field.prepare_training(scene, labels)
    batch = data.sample(field.config, torch.Generator().manual_seed(0))
    draws = field.train_draws(len(batch.rgb))
    assert draws["smoothness_jitter"].shape == (len(batch.rgb), 3)
    args = (batch.origins, batch.dirs, batch.band, draws, batch.rgb, batch.labels, batch.depth, (len(batch.rgb), 1, 1))
    with_prior = losses.chunk_loss(field, *args)
    off = dataclasses.replace(field.config, semantic_smoothness=0.0)
    field.config, on = off, field.config
    without = losses.chunk_loss(field, *args)
    field.config = on
    prior = sum(
        losses.semantic_smoothness(field, net, batch.origins, batch.dirs, p["depth"], draws["smoothness_jitter"], batch.labels < 0)
        for net, p in zip(field.networks.values(), field.passes(batch.origins, batch.dirs, True, batch.band, draws))
    )
    assert prior.item() > 0
    assert with_prior.item() == pytest.approx(without.item() + prior.item() / len(batch.rgb), rel=1e-5)
    prior.backward()
    semantic = field.networks["coarse"].semantic
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in semantic.parameters())


def test_training_with_the_prior_runs_and_stays_finite(scene):
    field = _field(scene, semantic_smoothness=1.0, steps=5)
    labels = scene.labels[scene.train_ids].copy()
    labels[:, ::2] = -1
    stats = field.fit(scene, labels, progress=False)
    assert stats.steps == 5 and math.isfinite(stats.final_loss)
