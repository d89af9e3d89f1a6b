"""The learned occupancy grid (semal_plugin.field.occupancy.DensityGrid, Instant-NGP's density grid;
docs/departures.md#learned-occupancy): its update on known densities, its checkpoint, the trainer's
bands after an update, and `run --no-depth` training with it."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from semal_plugin.adapters.semantic_nerf import SemanticNeRF
from semal_plugin.cli.main import main
from semal_plugin.field.occupancy import DensityGrid, OccupancyGrid
from semal_plugin.scene import load_scene

CPU = torch.device("cpu")


def _grid(shape=(4, 4, 4), voxel=0.5, **kw) -> DensityGrid:
    return DensityGrid(torch.zeros(shape), torch.zeros(3), voxel, **kw)


def test_update_decays_every_visible_cell_and_takes_the_max_at_the_chosen_ones():
    g = _grid()
    g.density.view(-1)[:] = torch.arange(64, dtype=torch.float32)
    g.density.view(-1)[5] = -1.0  # a cell no camera sees
    g.updates = 1
    before = g.density.clone().view(-1)
    cells = torch.tensor([0, 1, 2, 2])
    # density 10 where x < 1 m (cells 0..31 along the flat index), else 0
    g.update(lambda p: torch.where(p[:, 0] < 1.0, 10.0, 0.0), cells, 0.5, torch.Generator().manual_seed(0))
    want = torch.where(before >= 0, before * 0.5, before)
    want[[0, 1, 2]] = torch.maximum(want[[0, 1, 2]], torch.tensor(10.0))
    assert torch.equal(g.density.view(-1), want)
    assert g.density.view(-1)[5] == -1 and g.updates == 2
    # occupied: above min(-ln(1 - opacity) / voxel, mean of the visible cells)
    thr = min(-np.log1p(-0.01) / 0.5, float(want[want >= 0].mean()))
    assert torch.equal(g.occupied.view(-1), want > thr)
    assert torch.equal(g.distance == 0, g.occupied.flatten())


def test_the_grid_is_empty_until_its_first_update_and_then_holds_a_plane_exactly():
    g = _grid((8, 8, 8), voxel=0.25)
    assert not g.occupied.any()
    t0, t1, hits = g.bands(torch.tensor([[1.0, 1.0, 0.01]]), torch.tensor([[0.0, 0.0, 1.0]]), 0.1, 5.0)
    assert hits.item() == 0 and (t0[0, 0], t1[0, 0]) == (0.1, 5.0)  # warm-up: stratified over near..far

    def plane(p):  # an opaque slab filling the cell layer z in [1.0, 1.25)
        return torch.where((p[:, 2] >= 1.0) & (p[:, 2] < 1.25), 50.0, 0.0)

    gen = torch.Generator().manual_seed(0)
    for _ in range(6):  # the first update visits every cell, the later ones half of them
        g.update(plane, g.choose_cells(0.5, gen), 0.95, gen)
    want = torch.zeros(8, 8, 8, dtype=torch.bool)
    want[:, :, 4] = True
    assert torch.equal(g.occupied, want)
    t0, t1, hits = g.bands(torch.tensor([[1.0, 1.0, 0.01]]), torch.tensor([[0.0, 0.0, 1.0]]), 0.1, 5.0, runs=1)
    assert hits.item() == 1 and 0.85 <= t0[0, 0] <= 1.0 and 1.25 <= t1[0, 0] <= 1.4


def test_cells_no_training_camera_sees_are_never_occupied():
    K = np.array([[[10.0, 0, 5], [0, 10, 5], [0, 0, 1]]])
    c2w = np.eye(4)[None]  # at the origin, looking along +z
    g = DensityGrid.over_box(np.array([[-2.0, -2, -2], [2, 2, 2]]), 8, (K, c2w, (10, 10)), 0.1, 10.0)
    seen = g.density >= 0
    assert seen[:, :, 4:].any() and not seen[:, :, :4].any()  # behind the camera: unseen
    g.update(lambda p: torch.full((len(p),), 100.0), g.choose_cells(1.0, torch.Generator()), 0.95, torch.Generator())
    assert torch.equal(g.occupied, seen)


@pytest.fixture(scope="module")
def no_depth(tiny_scene_dir):
    return load_scene("replica", tiny_scene_dir, depth=False)


def _trained(scene, steps=80, **kw):
    cfg = dataclasses.replace(SemanticNeRF.preset("tiny"), mixed_precision="off", steps=steps, **kw)
    field = SemanticNeRF.create(scene, cfg, CPU, seed=0)
    field.fit(scene, scene.labels[scene.train_ids], progress=False)
    return field


def test_a_scene_without_depth_gets_the_learned_grid_and_its_checkpoint_round_trips(no_depth, tmp_path):
    field = _trained(no_depth)  # tiny: warm-up 50, an update every 25 steps: 2 updates
    g = field.learned_grid
    assert g is not None and g.updates == 2 and g.occupied.any()
    path = tmp_path / "field.ckpt"
    field.save(path)
    back = SemanticNeRF.load(path, CPU)
    h = back.learned_grid
    assert h is not None and h.updates == g.updates and (h.opacity, h.dilation) == (g.opacity, g.dilation)
    assert torch.equal(h.density, g.density) and torch.equal(h.occupied, g.occupied) and torch.equal(h.distance, g.distance)
    assert torch.equal(h.lo, g.lo) and h.voxel == g.voxel
    px = np.arange(20)
    a = field.render_pixels(no_depth, int(no_depth.test_ids[0]), px, px)
    b = back.render_pixels(no_depth, int(no_depth.test_ids[0]), px, px)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.depth, b.depth)
    assert isinstance(OccupancyGrid.from_state(g.state(), CPU), DensityGrid)


def test_depth_stays_the_default_where_the_scene_has_it_and_learned_is_selectable(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    cfg = SemanticNeRF.preset("tiny")
    assert type(SemanticNeRF.create(scene, cfg, CPU, 0).grid) is OccupancyGrid
    assert isinstance(SemanticNeRF.create(scene, dataclasses.replace(cfg, grid_source="learned"), CPU, 0).grid, DensityGrid)


def test_the_trainers_bands_after_an_update_are_a_fresh_march(no_depth):
    field = _trained(no_depth, steps=60)
    data = field.prepare_training(no_depth, no_depth.labels[no_depth.train_ids])
    cfg = field.config
    gen = torch.Generator().manual_seed(3)
    data.sample(cfg, gen)  # steps drawn ahead with the grid as it was
    field.update_grid()
    data.regrid(field.grid)
    for _ in range(data.AHEAD + 2):  # the steps drawn before the update and after it
        b = data.sample(cfg, gen)
        t0, t1, _ = field.grid.bands(b.origins, b.dirs, no_depth.near, no_depth.far, cfg.grid_runs)
        assert torch.equal(b.band[0], t0) and torch.equal(b.band[1], t1)


def _run_miou(scene_dir, out, *extra) -> float:
    args = ["run", "--model", "semantic_nerf", "--preset", "tiny", "--data", "replica", "--data-path", str(scene_dir),
            "--no-depth", "--initial-fraction", "1.0", "--rounds", "1", "--seed", "0", "--model-config.steps", "400",
            "--model-config.lr-decay-steps", "400", "--model-config.mixed-precision", "off", "--output", str(out),
            "--no-progress", *extra]
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 0
    return json.loads((out / "metrics.json").read_text())["rounds"][0]["miou"]


def test_run_without_depth_trains_with_the_learned_grid_better_than_stratified_samples(tiny_scene_dir, tmp_path):
    learned = _run_miou(tiny_scene_dir, tmp_path / "learned")
    cfg = json.loads((tmp_path / "learned" / "config.json").read_text())
    assert cfg["model_config"]["grid_source"] == "auto"
    with pytest.warns(UserWarning, match="has no sensor depth"):
        stratified = _run_miou(tiny_scene_dir, tmp_path / "stratified", "--model-config.grid-source", "depth")
    assert learned > stratified + 0.01, (learned, stratified)


def test_a_config_stored_before_grid_source_keeps_sampling_as_it_did():
    """A run or checkpoint written before the learned grid has no grid_source: it meant "depth"
    (a scene without depth kept the stratified fallback), not today's "auto"."""
    from semal_plugin.field.checkpoint import config_from_dict
    from semal_plugin.loop.config import RunConfig

    stored = dataclasses.asdict(SemanticNeRF.preset("tiny"))
    del stored["grid_source"]
    assert config_from_dict(SemanticNeRF.config_class, stored).grid_source == "depth"
    run = RunConfig.from_json({"model": "semantic_nerf", "model_config": stored})
    assert run.model_config.grid_source == "depth"
    fresh = dataclasses.asdict(SemanticNeRF.preset("tiny"))
    assert config_from_dict(SemanticNeRF.config_class, fresh).grid_source == fresh["grid_source"] == "auto"  # stored: kept
