"""Hash-grid field: the encoding against brute-force references, then the adapter end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.interpolate import RegularGridInterpolator

from semal_plugin.adapters.hash_encoding import PRIMES, HashEncoding, level_resolutions


def test_level_resolutions_follow_the_growth_factor():
    res = level_resolutions(16, 16, 2048)
    assert res[0] == 16 and res[-1] == 2048
    b = np.exp((np.log(2048) - np.log(16)) / 15)
    assert res == [int(np.floor(16 * b**lvl + 1e-6)) for lvl in range(16)]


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
