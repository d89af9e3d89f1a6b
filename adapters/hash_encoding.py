"""Instant-NGP multiresolution hash encoding in plain torch (Müller et al. 2022).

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
used as their two's-complement int32 values; tests/adapters/test_hash_grid.py checks the result against an
exact uint64 reference). Per-point work is laid out [level, corner, point] with the points
innermost, and the table is stored feature-major ([F, rows]), so every elementwise kernel runs
over long contiguous rows: with the points outermost, the innermost dimensions are the 2 vertices
of an axis or the 2 features, and the same kernels run several times slower on the CPU.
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
        self.num_dense = k = sum(dense)  # a prefix, since resolutions grow with the level
        sizes = [(r + 1) ** 3 if d else self.table_size for r, d in zip(self.resolutions, dense)]
        # Hashed levels start at a multiple of T (the dense block is padded), so a hashed row is
        # offset | hash: the offset bits lie above the hash bits and survive the xor unchanged.
        offsets, end = [], 0
        for lvl, size in enumerate(sizes):
            if lvl == k:
                end = -(-end // self.table_size) * self.table_size
            offsets.append(end)
            end += size
        if end >= 1 << 31:
            raise ValueError("hash table too large for int32 indices")
        self.level_sizes = sizes
        self.level_offsets = offsets
        # Instant-NGP initialises the table uniformly in [-1e-4, 1e-4].
        self.table = nn.Parameter(torch.empty(features_per_level, end).uniform_(-init_scale, init_scale))
        res = torch.tensor(self.resolutions, dtype=torch.float32)
        self.register_buffer("res", res[:, None, None], persistent=False)  # [L, 1, 1]
        # Per level and axis, the multiplier of the vertex coordinate: dense strides
        # (1, N+1, (N+1)^2) or the hash primes; the (lower, upper) vertex pair adds (0, multiplier).
        mult = torch.tensor(
            [[1, r + 1, (r + 1) ** 2] if d else list(_PRIMES_I32) for r, d in zip(self.resolutions, dense)],
            dtype=torch.int32,
        )
        self.register_buffer("mult", mult[..., None], persistent=False)  # [L, 3, 1]
        step = mult[..., None, None] * torch.tensor([0, 1], dtype=torch.int32)[:, None]
        self.register_buffer("pair_step", step, persistent=False)  # [L, 3, 2, 1]
        # Hashed levels keep the low log2(T) bits (& replaces % for a power-of-two T); dense keep all.
        mask = torch.tensor([-1 if d else self.table_size - 1 for d in dense], dtype=torch.int32)
        self.register_buffer("mask", mask[:, None, None, None], persistent=False)
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.int32).view(-1, 1, 1, 1, 1), persistent=False)
        self.register_buffer("one_zero", torch.tensor([[1.0], [0.0]]), persistent=False)
        self.register_buffer("minus_plus", torch.tensor([[-1.0], [1.0]]), persistent=False)

    @property
    def output_dim(self) -> int:
        return self.num_levels * self.features_per_level

    def corners(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Table rows and trilinear weights of the 8 vertices per level of points x [N, 3]:
        [L, 8, N] int32 and float, corner c = 4 dx + 2 dy + dz."""
        k = self.num_dense
        pos = x.clamp(0.0, 1.0).t().contiguous()[None] * self.res  # [L, 3, N], points innermost
        # A point on the upper face belongs to the last cell (weight 1 on its upper vertices).
        p0 = torch.minimum(pos.floor(), self.res - 1)
        frac = pos - p0
        # Per axis, the (lower, upper) vertex terms [L, 3, 2, N]; int32 products wrap mod 2^32,
        # which keeps the low bits the hash needs. The level offset goes into the x terms.
        pair = ((p0.to(torch.int32) * self.mult)[:, :, None, :] + self.pair_step) & self.mask
        px = pair[:, 0, :, None, None] + self.offsets
        py, pz = pair[:, 1, None, :, None], pair[:, 2, None, None, :]
        dense = px[:k] + py[:k] + pz[:k]  # x + y (N+1) + z (N+1)^2
        hashed = px[k:] ^ py[k:] ^ pz[k:]  # (x p1) xor (y p2) xor (z p3)
        idx = dense if k == self.num_levels else hashed if k == 0 else torch.cat([dense, hashed])
        wp = frac[:, :, None, :] * self.minus_plus + self.one_zero  # (1 - f, f) per axis
        w = wp[:, 0, :, None, None] * wp[:, 1, None, :, None] * wp[:, 2, None, None, :]
        return idx.view(self.num_levels, 8, -1), w.view(self.num_levels, 8, -1)  # -1: traced N stays dynamic

    # Eager even inside torch.compile (VolumetricConfig.compile): the hash relies on int32 products
    # wrapping mod 2^32, which compiled C++ (signed overflow) does not promise; compiled, the
    # table's backward wrote out of bounds and crashed the process.
    @torch.compiler.disable
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[N, L*F] features, level-major (a transposed view: the linear layers that read it take
        it without a copy)."""
        idx, w = self.corners(x)
        out = _TrilinearGather.apply(self.table, idx.long(), w)  # [F, L, N]
        return out.transpose(0, 1).reshape(self.output_dim, -1).t()


class _TrilinearGather(torch.autograd.Function):
    """(table [F, T], idx [L, 8, N] int64, w [L, 8, N]) -> [F, L, N]: sum_c w[l, c, n] table[:, idx[l, c, n]].

    One gather for all levels and features (index_select along the rows of the feature-major
    table). The backward is hand-written: one index_add_ of the weighted output gradient into the
    table (autograd would index_put_ the gathered block and differentiate the blend separately).
    """

    @staticmethod
    def forward(ctx, table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        feats = table.index_select(1, idx.view(-1)).view(table.shape[0], *idx.shape)  # the one gather
        ctx.save_for_backward(idx, w, table if ctx.needs_input_grad[2] else None)
        ctx.table_shape = table.shape
        return (feats * w).sum(2)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        idx, w, table = ctx.saved_tensors
        g = grad_out.contiguous()[:, :, None, :]  # [F, L, 1, N]
        grad_table = grad_w = None
        if ctx.needs_input_grad[0]:
            rows = (g * w).view(g.shape[0], -1)
            grad_table = grad_out.new_zeros(ctx.table_shape).index_add_(1, idx.view(-1), rows)
        if ctx.needs_input_grad[2]:  # only when the input points themselves need gradients
            feats = table.index_select(1, idx.view(-1)).view(table.shape[0], *idx.shape)
            grad_w = (feats * g).sum(0)
        return grad_table, None, grad_w
