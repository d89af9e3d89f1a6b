"""Volume-rendering helpers: known answers and brute-force references (semal_plugin.field.sampling, .occupancy)."""

import numpy as np
import pytest
import torch

from semal_plugin.field.occupancy import OccupancyGrid
from semal_plugin.field.sampling import (
    alpha_weights,
    composite,
    render_depth,
    sample_pdf,
    stratified_in_intervals,
    stratified_samples,
)


def _nerf_weights(sigma, t, norm):
    """Semantic-NeRF's raw2outputs, written out with a loop over samples (float64)."""
    sigma, t, norm = sigma.double(), t.double(), norm.double()
    delta = torch.cat([t[:, 1:] - t[:, :-1], torch.full_like(t[:, :1], 1e10)], -1) * norm[:, None]
    alpha = 1 - torch.exp(-sigma * delta)
    w = torch.zeros_like(alpha)
    trans = torch.ones(len(t), dtype=torch.float64)
    for i in range(t.shape[1]):
        w[:, i] = alpha[:, i] * trans
        trans = trans * (1 - alpha[:, i])
    return w


def _random_rays(r=64, s=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    t = torch.sort(torch.rand(r, s, generator=g) * 5 + 0.1, -1).values
    sigma = torch.rand(r, s, generator=g) ** 4 * 20  # mostly thin, some dense
    norm = 1 + torch.rand(r, generator=g)
    return sigma, t, norm


def test_weights_match_nerf_reference_and_sum_at_most_one():
    sigma, t, norm = _random_rays()
    w = alpha_weights(sigma, t, norm)
    assert torch.allclose(w.double(), _nerf_weights(sigma, t, norm), atol=1e-5)
    assert (w >= 0).all()
    assert (w.sum(-1) <= 1 + 1e-5).all()
    # Rays that are empty but for the (infinitely long) last interval lose nothing in front of it.
    w0 = alpha_weights(torch.zeros(3, 8), t[:3, :8], norm[:3])
    assert torch.allclose(w0.sum(-1), torch.zeros(3))


def test_huge_last_interval_does_not_break_transmittance():
    # With a dense last sample the 1e10 interval makes tau huge; weights must still sum to <= 1.
    t = torch.linspace(1, 2, 16).expand(4, 16).contiguous()
    sigma = torch.full((4, 16), 0.3)
    w = alpha_weights(sigma, t)
    assert torch.allclose(w.sum(-1), torch.ones(4), atol=1e-6)
    assert (w <= 1).all()


def test_single_opaque_sample_gives_its_depth():
    t = torch.tensor([[1.0, 1.5, 2.25, 3.0, 4.0]])
    sigma = torch.tensor([[0.0, 0.0, 1e6, 0.0, 0.0]])
    w = alpha_weights(sigma, t, torch.tensor([1.3]))
    assert torch.allclose(w, torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0]]))
    assert torch.allclose(render_depth(w, t), torch.tensor([2.25]))
    vals = torch.arange(15, dtype=torch.float32).reshape(1, 5, 3)
    assert torch.allclose(composite(w, vals), vals[:, 2])


def test_composite_equals_weighted_sum():
    sigma, t, norm = _random_rays(8, 16)
    w = alpha_weights(sigma, t, norm)
    v = torch.randn(8, 16, 5, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(composite(w, v), (w[..., None] * v).sum(1), atol=1e-6)


def test_stratified_samples_lie_in_their_bins_and_follow_the_generator():
    near = torch.tensor([0.5, 1.0, 2.0])
    far = torch.tensor([4.0, 1.5, 9.0])
    s = 10
    t = stratified_samples(near, far, s, perturb=True, generator=torch.Generator().manual_seed(3))
    grid = near[:, None] + (far - near)[:, None] * torch.linspace(0, 1, s)
    mids = 0.5 * (grid[:, 1:] + grid[:, :-1])
    lower = torch.cat([grid[:, :1], mids], -1)
    upper = torch.cat([mids, grid[:, -1:]], -1)
    assert ((t >= lower) & (t <= upper)).all()
    assert (t[:, 1:] >= t[:, :-1]).all()
    again = stratified_samples(near, far, s, perturb=True, generator=torch.Generator().manual_seed(3))
    other = stratified_samples(near, far, s, perturb=True, generator=torch.Generator().manual_seed(4))
    assert torch.equal(t, again)
    assert not torch.equal(t, other)
    assert torch.allclose(stratified_samples(near, far, s, perturb=False), grid)
    # Pre-drawn numbers (VolumetricRenderer.train_draws) give what the generator's own draw gives.
    u = torch.rand((3, s), generator=torch.Generator().manual_seed(3))
    assert torch.equal(stratified_samples(near, far, s, perturb=True, u=u), t)


def test_importance_samples_follow_the_weights():
    bins = torch.linspace(0, 10, 11).expand(200, 11).contiguous()
    weights = torch.full((200, 10), 0.01)
    weights[:, 6] = 0.91  # 91% of the mass in [6, 7)
    t = sample_pdf(bins, weights, 64, deterministic=False, generator=torch.Generator().manual_seed(0))
    assert t.shape == (200, 64)
    u = torch.rand((200, 64), generator=torch.Generator().manual_seed(0))
    assert torch.equal(sample_pdf(bins, weights, 64, deterministic=False, u=u), t)
    share = ((t >= 6) & (t < 7)).float().mean().item()
    mass = 0.91 / weights[0].sum().item()
    assert abs(share - mass) < 0.02
    assert ((t >= 0) & (t <= 10)).all()
    # Deterministic quantiles: the same samples every time, spread like the cdf.
    d = sample_pdf(bins, weights, 64, deterministic=True)
    assert torch.equal(d, sample_pdf(bins, weights, 64, deterministic=True))
    assert abs(((d >= 6) & (d < 7)).float().mean().item() - mass) < 0.03


def _wall_points(z, n=60):
    xs, ys = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], -1)


def test_occupancy_grid_bands_find_the_surfaces_in_order(tmp_path):
    # Two walls, at z = 2 and z = 3.5, seen from the origin looking along +z.
    pts = np.concatenate([_wall_points(2.0), _wall_points(3.5)])
    grid = OccupancyGrid.from_points(pts, resolution=64, dilation=1)
    g = torch.Generator().manual_seed(0)
    dirs = torch.cat([(torch.rand(100, 2, generator=g) - 0.5) * 0.5, torch.ones(100, 1)], -1)  # unit camera-z
    origins = torch.zeros(100, 3)
    t0, t1, hits = grid.bands(origins, dirs, near=0.1, far=10.0, runs=2)
    assert (hits == 2).all()
    # Each band holds its wall's depth (t is z-depth) and stays a few voxels thick.
    assert ((t0[:, 0] <= 2.0) & (t1[:, 0] >= 2.0)).all()
    assert ((t0[:, 1] <= 3.5) & (t1[:, 1] >= 3.5)).all()
    assert (t1 - t0 < 6 * grid.voxel).all() and (t1[:, 0] <= t0[:, 1]).all()
    # One run only: the first wall; a third run that does not exist is empty at the second's end.
    s0, s1, h1 = grid.bands(origins, dirs, 0.1, 10.0, runs=1)
    assert torch.equal(s0[:, 0], t0[:, 0]) and torch.equal(s1[:, 0], t1[:, 0]) and (h1 == 1).all()
    u0, u1, h3 = grid.bands(origins, dirs, 0.1, 10.0, runs=3)
    assert (h3 == 2).all() and torch.equal(u0[:, 2], u1[:, 2]) and torch.equal(u0[:, 2], t1[:, 1])
    # A ray pointing away from everything misses: no hit, the full near..far span.
    t0, t1, hits = grid.bands(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, -1.0]]), 0.1, 10.0, runs=2)
    assert hits.item() == 0 and t0[0, 0].item() == pytest.approx(0.1) and t1[0, 0].item() == pytest.approx(10.0)
    assert t0[0, 1].item() == t1[0, 1].item()
    # Checkpoint state round trip gives the same grid.
    path = tmp_path / "grid.pt"
    torch.save(grid.state(), path)
    back = OccupancyGrid.from_state(torch.load(path, weights_only=True), "cpu")
    assert torch.equal(back.occupied, grid.occupied) and torch.equal(back.lo, grid.lo) and back.voxel == grid.voxel
    # And so does its JSON form (ONNX metadata).
    back = OccupancyGrid.from_json(grid.to_json(), "cpu")
    assert torch.equal(back.occupied, grid.occupied) and torch.equal(back.lo, grid.lo) and back.voxel == grid.voxel


def test_stratified_in_intervals_fills_each_interval_by_length():
    t0 = torch.tensor([[1.0, 3.0, 5.0], [2.0, 4.0, 4.0]])
    t1 = torch.tensor([[2.0, 5.0, 5.0], [4.0, 4.0, 4.0]])  # lengths 1, 2, 0 and 2, 0, 0
    t = stratified_in_intervals(t0, t1, 300, perturb=True, generator=torch.Generator().manual_seed(0))
    inside = ((t[..., None] >= t0[:, None, :]) & (t[..., None] <= t1[:, None, :])).any(-1)
    assert inside.all() and (t[:, 1:] >= t[:, :-1]).all()
    first = ((t[0] >= 1) & (t[0] <= 2)).float().mean().item()
    assert abs(first - 1 / 3) < 0.02
    assert torch.allclose(stratified_in_intervals(t0[1:, :1], t1[1:, :1], 5, perturb=False), torch.linspace(2, 4, 5)[None])
