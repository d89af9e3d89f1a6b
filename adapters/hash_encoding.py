"""Instant-NGP multiresolution hash encoding in plain torch (REFERENCE.md, "Pure-torch hash grids").

L levels of F features each, one parameter table holding every level back to back. Level l has
resolution N_l = floor(N_min * b^l) with b = exp((ln N_max - ln N_min) / (L - 1)); its vertices are
the integer points 0..N_l of the unit cube scaled by N_l. Coarse levels with (N_l + 1)^3 <= T are
stored densely (no hashing, no collisions); finer ones use the spatial hash
(x * 1) xor (y * 2654435761) xor (z * 805459861) mod T with a power-of-two T, so `& (T - 1)`
replaces `% T`. A point's feature per level is the trilinear blend of its cell's 8 vertices.

Speed (the hot path has no Python loop over levels): the dense levels form a prefix (resolutions
grow), so indices are computed for two level groups with broadcasting, offset into the single
table, and fetched with ONE gather. Index math is int32: dense indices are far below 2^31, and the
hash only needs the low log2(T) bits of each product, which int32 wrap-around keeps (the primes are
used as their two's-complement int32 values; tests/test_hash_grid.py checks the result against an
exact uint64 reference).
"""

from __future__ import annotations

import math

import torch
from torch import nn

# Instant-NGP's primes, as int32 bit patterns (2654435761 > 2^31 wraps to a negative value).
PRIMES = (1, 2654435761, 805459861)
_PRIMES_I32 = tuple(p - (1 << 32) if p >= (1 << 31) else p for p in PRIMES)


def level_resolutions(num_levels: int, base_resolution: int, max_resolution: int) -> list[int]:
    """N_l = floor(N_min * b^l), b = exp((ln N_max - ln N_min) / (L - 1)) (Instant-NGP Eq. 2-3)."""
    if num_levels == 1:
        return [base_resolution]
    b = math.exp((math.log(max_resolution) - math.log(base_resolution)) / (num_levels - 1))
    # The small epsilon keeps floor(16 * b^(L-1)) == N_max despite rounding in exp/log.
    return [int(math.floor(base_resolution * b**lvl + 1e-6)) for lvl in range(num_levels)]


class HashEncoding(nn.Module):
    """Maps points in [0, 1]^3 to [N, num_levels * features_per_level] features (level-major)."""

    def __init__(
        self,
        num_levels: int = 16,
        features_per_level: int = 2,
        log2_table_size: int = 19,
        base_resolution: int = 16,
        max_resolution: int = 2048,
        init_scale: float = 1e-4,
    ) -> None:
        super().__init__()
        if not 1 <= log2_table_size <= 30:
            raise ValueError(f"log2_table_size must be in 1..30, got {log2_table_size}")
        self.num_levels = num_levels
        self.features_per_level = features_per_level
        self.table_size = 1 << log2_table_size
        self.resolutions = level_resolutions(num_levels, base_resolution, max_resolution)
        dense = [(r + 1) ** 3 <= self.table_size for r in self.resolutions]
        self.num_dense = sum(dense)  # a prefix, since resolutions grow with the level
        sizes = [(r + 1) ** 3 if d else self.table_size for r, d in zip(self.resolutions, dense)]
        offsets = [0]
        for s in sizes[:-1]:
            offsets.append(offsets[-1] + s)
        self.level_sizes = sizes
        self.level_offsets = offsets
        if offsets[-1] + sizes[-1] >= 1 << 31:
            raise ValueError("hash table too large for int32 indices")
        # Instant-NGP initialises the table uniformly in [-1e-4, 1e-4].
        self.table = nn.Parameter(
            torch.empty(offsets[-1] + sizes[-1], features_per_level).uniform_(-init_scale, init_scale)
        )
        k = self.num_dense
        res = torch.tensor(self.resolutions, dtype=torch.float32)
        self.register_buffer("res", res, persistent=False)
        self.register_buffer("res_i", res.to(torch.int32), persistent=False)
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.int32), persistent=False)
        # Dense strides per level and axis: index = x + y (N+1) + z (N+1)^2.
        r1 = torch.tensor([r + 1 for r in self.resolutions[:k]], dtype=torch.int32)
        self.register_buffer("dense_strides", torch.stack([torch.ones_like(r1), r1, r1 * r1], -1), persistent=False)
        self.register_buffer("primes", torch.tensor(_PRIMES_I32, dtype=torch.int32), persistent=False)

    @property
    def output_dim(self) -> int:
        return self.num_levels * self.features_per_level

    def corners(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Table rows and trilinear weights of the 8 vertices per level: [N, L, 8] int32 and float.

        Corner order is (dx, dy, dz) in binary with dz fastest.
        """
        pos = x.clamp(0.0, 1.0)[:, None, :] * self.res[:, None]  # [N, L, 3]
        # A point on the upper face belongs to the last cell (weight 1 on its upper vertices).
        p0 = torch.minimum(pos.floor(), (self.res - 1)[:, None]).to(torch.int32)
        frac = pos - p0
        k = self.num_dense
        parts = []
        if k > 0:
            a = p0[:, :k] * self.dense_strides  # [N, k, 3]
            s = self.dense_strides
            ax = torch.stack([a[..., 0], a[..., 0] + s[:, 0]], -1)  # [N, k, 2]
            ay = torch.stack([a[..., 1], a[..., 1] + s[:, 1]], -1)
            az = torch.stack([a[..., 2], a[..., 2] + s[:, 2]], -1)
            parts.append(ax[..., :, None, None] + ay[..., None, :, None] + az[..., None, None, :])
        if k < self.num_levels:
            h = p0[:, k:] * self.primes  # wraps mod 2^32; only the low bits matter
            p = self.primes
            hx = torch.stack([h[..., 0], h[..., 0] + p[0]], -1)
            hy = torch.stack([h[..., 1], h[..., 1] + p[1]], -1)
            hz = torch.stack([h[..., 2], h[..., 2] + p[2]], -1)
            hashed = hx[..., :, None, None] ^ hy[..., None, :, None] ^ hz[..., None, None, :]
            parts.append(hashed & (self.table_size - 1))
        idx = parts[0] if len(parts) == 1 else torch.cat(parts, 1)
        idx = idx.reshape(x.shape[0], self.num_levels, 8) + self.offsets[:, None]
        wx = torch.stack([1 - frac[..., 0], frac[..., 0]], -1)
        wy = torch.stack([1 - frac[..., 1], frac[..., 1]], -1)
        wz = torch.stack([1 - frac[..., 2], frac[..., 2]], -1)
        w = (wx[..., :, None, None] * wy[..., None, :, None] * wz[..., None, None, :]).reshape(idx.shape)
        return idx, w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idx, w = self.corners(x)
        return _TrilinearGather.apply(self.table, idx, w).reshape(x.shape[0], self.output_dim)


def _gather_rows(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """table[idx] for flat int32 idx, [M, F]. Rows of two float32 are fetched as single 8-byte
    elements (a float64 view): a 1-D index_select is several times faster than row indexing."""
    if table.dtype == torch.float32 and table.shape[1] == 2 and table.is_contiguous():
        return table.view(torch.float64).view(-1).index_select(0, idx).view(torch.float32).view(-1, 2)
    return table.index_select(0, idx)


class _TrilinearGather(torch.autograd.Function):
    """out[n, l] = sum_c w[n, l, c] table[idx[n, l, c]], with a hand-written backward: one
    index_add_ of the weighted output gradient into the table, instead of autograd's index_put_
    (accumulate) of the gathered [N, L, 8, F] block followed by the blend's own backward."""

    @staticmethod
    def forward(ctx, table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        feats = _gather_rows(table, idx.reshape(-1)).view(*idx.shape, table.shape[1])  # the one gather
        ctx.save_for_backward(idx, w, table if ctx.needs_input_grad[2] else None)
        ctx.table_shape = table.shape
        return (feats * w[..., None]).sum(2)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        idx, w, table = ctx.saved_tensors
        flat = idx.reshape(-1).long()  # index_add_ is far slower with int32 indices on the CPU
        grad_table = grad_w = None
        if ctx.needs_input_grad[0]:
            rows = (grad_out[:, :, None, :] * w[..., None]).reshape(flat.shape[0], -1)
            grad_table = grad_out.new_zeros(ctx.table_shape).index_add_(0, flat, rows)
        if ctx.needs_input_grad[2]:  # only when the input points themselves need gradients
            feats = _gather_rows(table, idx.reshape(-1)).view(*idx.shape, -1)
            grad_w = (feats * grad_out[:, :, None, :]).sum(-1)
        return grad_table, None, grad_w
