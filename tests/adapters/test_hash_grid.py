"""Hash-grid field: the encoding against brute-force references, then what is particular to the
adapter (held-out quality, compositing weights, presets, the no-depth fallback); the contract every
adapter meets is tests/adapters/test_contract.py's."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.interpolate import RegularGridInterpolator

from semal_plugin.adapters.hash_encoding import PRIMES, HashEncoding, level_resolutions
from semal_plugin.adapters.hash_grid import HashGridField, spherical_harmonics
from semal_plugin.field import get_adapter
from semal_plugin.loop.metrics import compute_metrics
from semal_plugin.geometry.rays import frame_rays
from semal_plugin.field.sampling import alpha_weights, stratified_samples


def test_level_resolutions_and_dense_levels():
    # Instant-NGP's 16 levels from 16 to 2048: b = 2^(7/15), N_l = floor(16 b^l).
    expected = [16, 22, 30, 42, 58, 80, 111, 153, 212, 294, 406, 561, 776, 1072, 1482, 2048]
    assert level_resolutions(16, 16, 2048) == expected
    enc = HashEncoding(num_levels=16, log2_table_size=16, max_resolution=2048)
    assert enc.num_dense == 3  # (N+1)^3 <= 2^16 for N = 16, 22, 30; 43^3 > 2^16
    assert all(o % enc.table_size == 0 for o in enc.level_offsets[enc.num_dense :])


def _vertex_rows(enc: HashEncoding, level: int) -> np.ndarray:
    """Table row of every vertex of one level, [N+1, N+1, N+1] indexed (x, y, z), computed exactly."""
    r = enc.resolutions[level]
    g = np.arange(r + 1, dtype=np.uint64)
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    if level < enc.num_dense:
        rows = x + y * np.uint64(r + 1) + z * np.uint64((r + 1) ** 2)
    else:
        p = [np.uint64(q) for q in PRIMES]
        rows = ((x * p[0]) ^ (y * p[1]) ^ (z * p[2])) & np.uint64(enc.table_size - 1)
    return rows.astype(np.int64) + enc.level_offsets[level]


@pytest.mark.parametrize("log2t", [12, 7])  # 2^12: all levels dense; 2^7: mostly hashed (collisions)
def test_encoding_equals_trilinear_reference(log2t):
    torch.manual_seed(0)
    enc = HashEncoding(num_levels=4, features_per_level=2, log2_table_size=log2t, base_resolution=4, max_resolution=12)
    assert enc.num_dense == (4 if log2t == 12 else 1)
    with torch.no_grad():
        enc.table.uniform_(-1, 1)
    x = torch.rand(500, 3)
    x[:5] = torch.tensor([[0, 0, 0], [1, 1, 1], [1, 0, 0.5], [0.25, 0.5, 0.75], [0.999, 1e-7, 1]])
    got = enc(x).detach().numpy().reshape(500, 4, 2)
    table = enc.table.detach().numpy().T  # [rows, F]
    for level, r in enumerate(enc.resolutions):
        grid = table[_vertex_rows(enc, level)]  # [r+1, r+1, r+1, F]
        axis = np.arange(r + 1, dtype=np.float64)
        ref = RegularGridInterpolator((axis, axis, axis), grid)(x.numpy().astype(np.float64) * r)
        np.testing.assert_allclose(got[:, level], ref, atol=1e-5)


def test_gradient_reaches_exactly_the_eight_corners_per_level():
    enc = HashEncoding(num_levels=3, features_per_level=2, log2_table_size=8, base_resolution=2, max_resolution=9)
    assert 0 < enc.num_dense < enc.num_levels  # both kinds of level
    x = torch.tensor([[0.31, 0.62, 0.47]])
    enc(x).sum().backward()
    grad = enc.table.grad.abs().sum(0).numpy()
    expected = np.zeros_like(grad, dtype=bool)
    for level, r in enumerate(enc.resolutions):
        p0 = np.floor(x.numpy()[0] * r).astype(int)
        rows = _vertex_rows(enc, level)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    expected[rows[p0[0] + dx, p0[1] + dy, p0[2] + dz]] = True
    np.testing.assert_array_equal(grad > 0, expected)
    # The gradient of a level's summed output w.r.t. its corner rows is the trilinear weights: they sum to 1.
    for level in range(enc.num_levels):
        lo, hi = enc.level_offsets[level], enc.level_offsets[level] + enc.level_sizes[level]
        np.testing.assert_allclose(enc.table.grad[0, lo:hi].sum().item(), 1.0, atol=1e-6)


def test_gradients_match_autograd_of_a_plain_gather():
    """The hand-written backward against autograd through table[idx] (table and input points)."""
    torch.manual_seed(1)
    enc = HashEncoding(num_levels=3, features_per_level=2, log2_table_size=7, base_resolution=3, max_resolution=10)
    with torch.no_grad():
        enc.table.uniform_(-1, 1)
    x = torch.rand(64, 3, requires_grad=True)
    g = torch.randn(64, enc.output_dim)
    (enc(x) * g).sum().backward()
    got_table, got_x = enc.table.grad.clone(), x.grad.clone()
    enc.table.grad, x.grad = None, None
    idx, w = enc.corners(x)  # [L, 8, N]
    ref = (enc.table[:, idx.long()] * w).sum(2).permute(2, 1, 0).reshape(64, -1)
    (ref * g).sum().backward()
    torch.testing.assert_close(got_table, enc.table.grad)
    torch.testing.assert_close(got_x, x.grad)


def test_spherical_harmonics_are_orthonormal():
    """Monte Carlo over the sphere: E[Y_i Y_j] * 4 pi = identity for the 16 coefficients of degree 4."""
    d = torch.nn.functional.normalize(torch.randn(400_000, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    y = spherical_harmonics(d.double(), 4)
    gram = (y.T @ y) / len(d) * 4 * np.pi
    np.testing.assert_allclose(gram.numpy(), np.eye(16), atol=0.02)


# ----- the adapter end to end, on the tiny built-in room --------------------------------------


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """The fields here are tiny: two intra-op threads only add synchronisation, which on a shared,
    oversubscribed 2-core machine slowed these fits down by over 20x."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from semal_plugin.scene.synthetic import synthetic_scene

    return synthetic_scene(seed=0, width=48, height=36, num_frames=30, cache_dir=tmp_path_factory.mktemp("hg"))


def _train_labels(scene):
    return scene.labels[scene.train_ids].astype(np.int64)


def _predict(field, scene, frames):
    w, h = scene.image_size
    return np.stack([field.render_frame(scene, int(f)).logits.argmax(-1).numpy().reshape(h, w) for f in frames])


def _miou(field, scene, frames, region=np.s_[:, :, :]):
    pred = _predict(field, scene, frames)
    return compute_metrics(scene.labels[frames][region], pred[region], scene.num_classes).miou


@pytest.fixture(scope="module")
def trained(scene):
    field = HashGridField.create(scene, HashGridField.preset("tiny"), torch.device("cpu"), seed=0)
    field.fit(scene, _train_labels(scene), progress=False)
    return field


def test_tiny_preset_beats_chance_on_held_out_frames(scene, trained):
    untrained = HashGridField.create(scene, HashGridField.preset("tiny"), torch.device("cpu"), seed=0)
    before = _miou(untrained, scene, scene.test_ids)
    after = _miou(trained, scene, scene.test_ids)
    # 24 classes: chance is ~0.04; the untrained field predicts one class nearly everywhere.
    print(f"held-out mIoU untrained {before:.3f} trained {after:.3f}")
    assert before < 0.05
    assert after > 0.2, after


def test_rendering_weights_sum_to_at_most_one(scene, trained):
    """Compositing weights of the trained network along dense rays: in [0, 1], summing to <= 1."""
    f = int(scene.train_ids[0])
    w, h = scene.image_size
    o, d = frame_rays(scene.intrinsics[f], scene.poses[f], w, h)
    o, d = torch.from_numpy(o), torch.from_numpy(d)
    t = stratified_samples(torch.full((len(o),), scene.near), torch.full((len(o),), scene.far), 128, perturb=False)
    net = trained.coarse
    with torch.no_grad():
        raw, _, _ = net(o[:, None] + t[..., None] * d[:, None], torch.nn.functional.normalize(d, dim=-1))
        weights = alpha_weights(torch.exp(raw.clamp(max=15.0)), t, d.norm(dim=-1))  # the "exp" activation
    assert trained.config.density_activation == "exp"
    assert torch.isfinite(weights).all() and (weights >= 0).all()
    assert (weights.sum(-1) <= 1 + 1e-5).all()
    assert weights.sum(-1).mean() > 0.5  # the trained field is mostly opaque where the room is


def test_registered_and_presets_sized_as_described():
    assert get_adapter("hash_grid") is HashGridField
    assert tuple(HashGridField.presets) == ("tiny", "fast", "paper")
    paper = HashGridField.presets["paper"]
    assert (paper.num_levels, paper.log2_table_size, paper.max_resolution) == (16, 19, 2048)
    for name in ("smooth", "plain"):
        assert replace(paper, semantic_input=name).semantic_input == name


def test_scene_without_depth_falls_back_to_hierarchical_sampling(scene):
    no_depth = replace(scene, depths=None)
    cfg = replace(HashGridField.presets["tiny"], steps=3)
    field = HashGridField.create(no_depth, cfg, torch.device("cpu"), seed=0)
    assert field.grid is None and field.fine is not None
    assert (field.config.n_coarse, field.config.n_fine) == (cfg.fallback_coarse, cfg.fallback_fine)
    stats = field.fit(no_depth, _train_labels(scene), progress=False)
    assert np.isfinite(stats.final_loss)
    out = field.render_pixels(no_depth, int(scene.test_ids[0]), np.arange(5), np.arange(5))
    assert out.logits.shape == (5, scene.num_classes) and torch.isfinite(out.depth).all()
