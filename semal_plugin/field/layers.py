"""Layer arithmetic shared by the point networks."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None, blocks: int = 1) -> torch.Tensor:
    """F.linear(x, weight, bias) of a 2-D x [M, in]. With blocks > 1, in CPU training, it runs as
    one GEMM per block of M / blocks rows (a bmm against the weight expanded over the blocks; one
    block per intra-op thread): the same output and input gradient, and the weight gradient, long
    in M and small in in x out, as one GEMM per block summed (split-K) rather than MKL's own
    threading of it, which ran it ~20% slower on 2 threads (README, "Where the step's time goes
    now"). Plain F.linear elsewhere: CUDA, no gradient, tracing for ONNX, M not a multiple of
    blocks."""
    m = x.shape[0]
    if blocks < 2 or m % blocks or x.device.type != "cpu" or not torch.is_grad_enabled() or torch.jit.is_tracing():
        return F.linear(x, weight, bias)
    xb = x.view(blocks, m // blocks, x.shape[1])  # splits dim 0 only: a view of any row stride
    w = weight.t().expand(blocks, -1, -1)
    y = torch.bmm(xb, w) if bias is None else torch.baddbmm(bias, xb, w)
    return y.view(m, weight.shape[0])
