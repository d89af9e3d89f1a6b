"""The per-pixel ray table of depth-guided training (semal_plugin.field.trainer.TrainingData):
a step's rays, bands and targets drawn from it are the ones computed per step, bit for bit."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from semal_plugin.adapters.semantic_nerf import SemanticNeRF
from semal_plugin.field import trainer
from semal_plugin.scene import load_scene

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def field_and_scene(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    cfg = dataclasses.replace(SemanticNeRF.preset("tiny"), mixed_precision="off")
    return SemanticNeRF.create(scene, cfg, CPU, seed=0), scene


def _batches(data, cfg, n=3, seed=7):
    g = torch.Generator().manual_seed(seed)
    return [data.sample(cfg, g) for _ in range(n)]


def test_table_rows_equal_the_rays_bands_and_targets_computed_per_pixel(field_and_scene):
    field, scene = field_and_scene
    data = field.prepare_training(scene, scene.labels[scene.train_ids])
    assert data.table is not None and field.grid is not None
    flat = torch.randint(data.n * data.h * data.w, (500,), generator=torch.Generator().manual_seed(0))
    o, d = data.rays(flat)
    t0, t1, _ = field.grid.bands(o, d, scene.near, scene.far, field.config.grid_runs)
    k = field.config.grid_runs
    row = data.table[flat]
    assert torch.equal(row[:, :3], o) and torch.equal(row[:, 3:6], d)
    assert torch.equal(row[:, 6 : 6 + k], t0) and torch.equal(row[:, 6 + k : 6 + 2 * k], t1)
    assert torch.equal(row[:, 6 + 2 * k : 9 + 2 * k], data.images[flat].to(torch.float32) / 255.0)
    assert torch.equal(row[:, 9 + 2 * k], data.depths[flat])


def test_batches_from_the_table_equal_the_per_step_path(field_and_scene, monkeypatch):
    field, scene = field_and_scene
    cfg = field.config
    labels = scene.labels[scene.train_ids]
    with_table = field.prepare_training(scene, labels)
    monkeypatch.setattr(trainer, "TABLE_MAX_BYTES", 0)  # a scene too large for the table
    per_step = field.prepare_training(scene, labels)
    assert with_table.table is not None and per_step.table is None
    n = trainer.TrainingData.AHEAD + 3  # across a block of steps drawn together
    for a, b in zip(_batches(with_table, cfg, n), _batches(per_step, cfg, n)):
        for name in ("origins", "dirs", "rgb", "labels", "depth"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
        assert torch.equal(a.band[0], b.band[0]) and torch.equal(a.band[1], b.band[1])


def test_the_table_is_built_only_where_a_fit_draws_as_many_rays_as_there_are_pixels(field_and_scene):
    field, scene = field_and_scene
    labels = scene.labels[scene.train_ids]
    pixels = labels.size
    cfg = field.config
    assert cfg.steps * cfg.rays_per_step >= pixels and field.prepare_training(scene, labels).table is not None
    short = type(field).create(scene, dataclasses.replace(cfg, steps=pixels // cfg.rays_per_step - 1), CPU, seed=0)
    data = short.prepare_training(scene, labels)
    assert data.table is None
    batch = data.sample(short.config, torch.Generator().manual_seed(0))
    t0, t1, _ = short.grid.bands(batch.origins, batch.dirs, scene.near, scene.far, short.config.grid_runs)
    assert torch.equal(batch.band[0], t0) and torch.equal(batch.band[1], t1)
