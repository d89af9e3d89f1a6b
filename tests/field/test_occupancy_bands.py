"""OccupancyGrid.bands indexes voxels in float32 arithmetic on grids below 2^24 voxels: the same
bands, bit for bit, as the int64 index path it replaces (which large grids keep)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semal_plugin.field.occupancy import OccupancyGrid


@pytest.mark.parametrize("runs", [1, 2])
def test_float_voxel_index_gives_the_bands_of_the_int64_index(monkeypatch, runs):
    rng = np.random.default_rng(0)
    # Two walls and a box of points; rays from inside the room in every direction.
    wall = np.stack(np.meshgrid(np.linspace(0, 4, 60), np.linspace(0, 3, 45), indexing="ij"), -1).reshape(-1, 2)
    pts = np.concatenate([
        np.c_[wall[:, 0], wall[:, 1], np.zeros(len(wall))],
        np.c_[wall[:, 0], wall[:, 1], np.full(len(wall), 2.5)],
        rng.random((3000, 3)) * [0.8, 0.8, 0.8] + [1.5, 1.0, 0.8],
    ]).astype(np.float32)
    grid = OccupancyGrid.from_points(pts, resolution=64, dilation=1)
    origins = torch.from_numpy((rng.random((5000, 3)) * [3.5, 2.5, 2.0] + [0.2, 0.2, 0.25]).astype(np.float32))
    dirs = torch.from_numpy(rng.standard_normal((5000, 3)).astype(np.float32))
    fast = grid.bands(origins, dirs, 0.05, 8.0, runs)
    monkeypatch.setattr(OccupancyGrid, "FLOAT_INDEX_MAX", 0)  # every grid takes the int64 path
    slow = grid.bands(origins, dirs, 0.05, 8.0, runs)
    assert int((fast[2] > 0).sum()) > 1000  # most rays meet a surface
    for a, b in zip(fast, slow):
        assert torch.equal(a, b)
