"""The speed work of the field core that is not an optimiser or a compiled step: precision,
denormal flushing, split-K GEMMs and FLOP counting.

None of it changes what a field computes beyond float32 rounding (bf16 where `mixed_precision`
chooses it); a reader who wants NeRF's computation can skip this module. The speed work lives in
three modules side by side:

- this one: which precision the point networks run in (AMX / bf16 probing, `use_bf16`), float32
  denormal gradients flushed to zero, `linear` (split-K weight gradients), FLOP counting for bench;
- `flat_adam.py`: `FlatAdam`, Adam over one flat tensor of every parameter;
- `compiled.py`: the training step under torch.compile (per chunk, or one graph for the whole
  step) and the process-wide compile state.

What each measured: docs/performance.md#what-made-training-faster, #where-a-training-step-goes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

if TYPE_CHECKING:
    from .renderer import VolumetricRenderer


# ----- precision (VolumetricConfig.mixed_precision) --------------------------------------------
def cpu_has_amx() -> bool:
    """Whether this CPU has AMX bf16 tiles (Intel Sapphire Rapids and later), as torch's runtime
    CPU probe (cpuinfo) reports them; older torch without that probe: its private AMX check."""
    caps = getattr(torch.cpu, "get_capabilities", None)
    if callable(caps):
        c = caps()
        return bool(c.get("amx_bf16", False) and c.get("amx_tile", False))
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
    return bool(amx()) if callable(amx) else False


def native_bf16(device: torch.device) -> bool:
    """Whether `device` runs bfloat16 matmuls natively, i.e. faster than float32: a CPU with AMX,
    or a CUDA GPU with bf16 tensor cores (compute capability 8.0+, not the emulated path). Without
    AMX a CPU's bf16 matmuls are converted or emulated and run below its fp32 rate (AVX-512 without
    AMX: ~1/4 of it; docs/performance.md#precision), so nothing else counts as native."""
    device = torch.device(device)
    if device.type == "cuda":
        try:
            return bool(torch.cuda.is_bf16_supported(including_emulation=False))
        except TypeError:  # older torch: no emulation switch
            return torch.cuda.get_device_capability(device) >= (8, 0)
    return device.type == "cpu" and cpu_has_amx()


def choose_bf16(mode: str, native: bool) -> bool:
    """The precision decision: "bf16" always, "off" never, "auto" exactly where bf16 is native."""
    if mode not in ("off", "bf16", "auto"):
        raise ValueError(f"mixed_precision must be 'off', 'bf16' or 'auto', got {mode!r}")
    return mode == "bf16" or (mode == "auto" and native)


def use_bf16(mode: str, device: torch.device) -> bool:
    """Whether `mixed_precision=mode` runs the point network in bfloat16 on `device`."""
    return choose_bf16(mode, native_bf16(device) if mode == "auto" else False)


# ----- denormals (VolumetricConfig.flush_denormal_grads) ---------------------------------------
_FLT_MIN = float(torch.finfo(torch.float32).tiny)


def flush_denormals(grad: torch.Tensor) -> torch.Tensor:
    """grad with its float32 denormals (0 < |g| < 2^-126) set to 0."""
    if grad.dtype != torch.float32:
        return grad
    return torch.where(grad.abs() < _FLT_MIN, torch.zeros((), dtype=grad.dtype, device=grad.device), grad)


class FlushDenormalGrad(torch.autograd.Function):
    """Identity whose backward flushes float32 denormal gradients to 0 (VolumetricConfig.
    flush_denormal_grads); a Function rather than a tensor hook, so that torch.compile traces it."""

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        return x.view_as(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        pass

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return flush_denormals(grad)


# ----- split-K GEMMs (SemanticNeRFConfig.split_k) ----------------------------------------------
def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None, blocks: int = 1) -> torch.Tensor:
    """F.linear(x, weight, bias) of a 2-D x [M, in]. With blocks > 1, in CPU training, it runs as
    one GEMM per block of M / blocks rows (a bmm against the weight expanded over the blocks; one
    block per intra-op thread): the same output and input gradient, and the weight gradient, long
    in M and small in in x out, as one GEMM per block summed (split-K) rather than MKL's own
    threading of it, which ran it ~20% slower on 2 threads (docs/performance.md#where-a-training-step-goes).
    Plain F.linear elsewhere: CUDA, no gradient, tracing for ONNX, M not a multiple of blocks."""
    m = x.shape[0]
    if blocks < 2 or m % blocks or x.device.type != "cpu" or not torch.is_grad_enabled() or torch.jit.is_tracing():
        return F.linear(x, weight, bias)
    xb = x.view(blocks, m // blocks, x.shape[1])  # splits dim 0 only: a view of any row stride
    w = weight.t().expand(blocks, -1, -1)
    y = torch.bmm(xb, w) if bias is None else torch.baddbmm(bias, xb, w)
    return y.view(m, weight.shape[0])


# ----- FLOP counting (bench's FLOP rate) -------------------------------------------------------
def linear_flops(module: nn.Module) -> int:
    """Forward FLOPs of one sample through every nn.Linear of a module: sum of 2*in*out."""
    return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, nn.Linear))


def forward_flops_per_ray(field: "VolumetricRenderer") -> float:
    """Forward MLP FLOPs of one ray through every pass of a field. A network may define
    flops_per_sample() and flops_per_ray(); otherwise every nn.Linear counts per sample."""

    def per(net, n):
        s = net.flops_per_sample() if hasattr(net, "flops_per_sample") else linear_flops(net)
        r = net.flops_per_ray() if hasattr(net, "flops_per_ray") else 0
        return n * s + r

    c, f = field.config.n_coarse, field.config.n_fine
    return per(field.coarse, c) + (per(field.fine, c + f) if field.fine is not None else 0)
