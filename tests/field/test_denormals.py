"""flush_denormal_grads (VolumetricConfig): float32 denormal gradients set to 0 while training, a
speed option of the CPU presets that changes no gradient by more than the denormal range."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from semal_plugin.adapters.hash_grid import HashGridField
from semal_plugin.adapters.semantic_nerf import SemanticNeRF
from semal_plugin.field.performance import flush_denormals
from semal_plugin.field.trainer import train_step
from semal_plugin.scene import load_scene

TINY = torch.finfo(torch.float32).tiny


def test_flush_zeroes_exactly_the_denormals():
    g = torch.tensor([0.0, TINY, -TINY, TINY / 2, -TINY / 1024, 1e-45, 1.0, -3e-20, float("inf")])
    out = flush_denormals(g)
    assert out.dtype == g.dtype
    assert out.tolist() == [0.0, TINY, -TINY, 0.0, 0.0, 0.0, 1.0, g[7].item(), float("inf")]
    half = torch.tensor([1e-6], dtype=torch.float16)
    assert flush_denormals(half) is half  # only float32 is touched


def test_cpu_presets_flush_and_the_paper_preset_does_not():
    for cls in (SemanticNeRF, HashGridField):
        assert cls.preset("fast").flush_denormal_grads and cls.preset("tiny").flush_denormal_grads
    assert not SemanticNeRF.preset("paper").flush_denormal_grads
    assert not HashGridField.preset("paper").flush_denormal_grads


@pytest.mark.parametrize("cls", [SemanticNeRF, HashGridField])
def test_flushed_gradients_differ_only_in_the_denormal_range(tiny_scene_dir, cls):
    scene = load_scene("replica", tiny_scene_dir)
    base = dataclasses.replace(cls.preset("tiny"), mixed_precision="off")
    labels = scene.labels[scene.train_ids]
    grads = []
    for flush in (False, True):
        field = cls.create(scene, dataclasses.replace(base, flush_denormal_grads=flush), torch.device("cpu"), seed=3)
        data = field.prepare_training(scene, labels)
        for net in field.networks.values():
            net.train()
        train_step(field, data.sample(field.config, field._gen))
        grads.append([p.grad.clone() for net in field.networks.values() for p in net.parameters()])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-30)
