"""Volume-rendering helpers shared by every adapter: sampling, alpha compositing, rendered depth.

All functions take and return torch tensors on any device (they use the device of their inputs).
Callers holding numpy arrays (e.g. the ONNX adapter, whose onnxruntime outputs are numpy) wrap them
with `torch.from_numpy`, which is zero-copy on the CPU, and call these functions unchanged.

Conventions (semal_plugin.geometry.rays): ray directions have unit camera-z, so the ray parameter t is
z-depth and the rendered depth `sum_i w_i t_i` is z-depth, the paper's D(r) (Sec. III-B). Density is
per metre, so the spacing between samples is `delta_t * ||d||` (Semantic-NeRF's raw2outputs).
"""

from __future__ import annotations

import torch

LAST_DELTA = 1e10  # NeRF / Semantic-NeRF: the last sample's interval reaches to infinity


def stratified_samples(
    near: torch.Tensor,
    far: torch.Tensor,
    n_samples: int,
    *,
    perturb: bool,
    generator: torch.Generator | None = None,
    u: torch.Tensor | None = None,
) -> torch.Tensor:
    """NeRF's stratified sampling of t in [near, far], [R, S], sorted along each ray.

    near, far: [R]. The S points of `linspace(near, far, S)` define bins between midpoints (the first
    and last bins are half-width, as in NeRF); with perturb each sample is uniform in its bin,
    without it the samples are the linspace points themselves. u: the uniform draws [R, S] of the
    perturbation, drawn from `generator` when None.
    """
    s = torch.linspace(0.0, 1.0, n_samples, device=near.device, dtype=near.dtype)
    t = near[:, None] + (far - near)[:, None] * s
    if not perturb or n_samples < 2:
        return t
    mids = 0.5 * (t[:, 1:] + t[:, :-1])
    lower = torch.cat([t[:, :1], mids], -1)
    upper = torch.cat([mids, t[:, -1:]], -1)
    if u is None:
        u = torch.rand(t.shape, generator=generator, device=t.device, dtype=t.dtype)
    return lower + (upper - lower) * u


def sample_pdf(
    bins: torch.Tensor,
    weights: torch.Tensor,
    n_samples: int,
    *,
    deterministic: bool,
    generator: torch.Generator | None = None,
    u: torch.Tensor | None = None,
) -> torch.Tensor:
    """Importance samples [R, n] from the piecewise-constant pdf `weights` [R, B] on `bins` [R, B+1].

    NeRF's sample_pdf (inverse-transform sampling; +1e-5 on the weights keeps empty rays defined).
    deterministic: evenly spaced quantiles instead of uniform random ones (NeRF at test time).
    u: the random quantiles [R, n], drawn from `generator` when None.
    """
    weights = weights + 1e-5
    pdf = weights / weights.sum(-1, keepdim=True)
    cdf = torch.cumsum(pdf, -1)
    cdf = torch.cat([torch.zeros_like(cdf[:, :1]), cdf], -1)  # [R, B+1]
    shape = (cdf.shape[0], n_samples)
    if deterministic:
        u = torch.linspace(0.0, 1.0, n_samples, device=cdf.device, dtype=cdf.dtype).expand(shape)
    elif u is None:
        u = torch.rand(shape, generator=generator, device=cdf.device, dtype=cdf.dtype)
    u = u.contiguous()
    idx = torch.searchsorted(cdf.contiguous(), u, right=True)
    below = (idx - 1).clamp(min=0)
    above = idx.clamp(max=cdf.shape[-1] - 1)
    cdf0, cdf1 = cdf.gather(-1, below), cdf.gather(-1, above)
    bin0, bin1 = bins.gather(-1, below), bins.gather(-1, above)
    denom = cdf1 - cdf0
    denom = torch.where(denom < 1e-5, torch.ones_like(denom), denom)
    return bin0 + (u - cdf0) / denom * (bin1 - bin0)


def alpha_weights(sigma: torch.Tensor, t: torch.Tensor, ray_norm: torch.Tensor | None = None) -> torch.Tensor:
    """Compositing weights w_i = T_i (1 - exp(-sigma_i delta_i)), [R, S] (paper Sec. III-B).

    sigma: [R, S] non-negative densities per metre at the sorted ray parameters t [R, S].
    ray_norm: [R] lengths of the (unit camera-z) directions that turn delta_t into metres.
    T_i = exp(-sum_{j<i} sigma_j delta_j) is evaluated as an exclusive cumulative sum, which equals
    NeRF's cumprod of (1 - alpha) without its 1e-10 fudge and with a cheaper backward.
    """
    delta = torch.cat([t[:, 1:] - t[:, :-1], torch.full_like(t[:, :1], LAST_DELTA)], -1)
    if ray_norm is not None:
        delta = delta * ray_norm[:, None]
    tau = sigma * delta
    alpha = 1.0 - torch.exp(-tau)
    # Exclusive cumulative sum (optical depth in front of sample i), not cumsum - tau: the last
    # tau is ~1e10 and would cancel the others away in float32.
    acc = torch.cat([torch.zeros_like(tau[:, :1]), torch.cumsum(tau[:, :-1], -1)], -1)
    return alpha * torch.exp(-acc)


def composite(weights: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """sum_i w_i v_i: weights [R, S], values [R, S, K] -> [R, K] (rgb, semantic logits, features)."""
    return (weights.unsqueeze(-1) * values).sum(1)  # 2x faster than bmm at a few samples a ray


def render_depth(weights: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """D(r) = sum_i w_i t_i, [R]; z-depth because directions have unit camera-z (paper Sec. III-B)."""
    return (weights * t).sum(-1)


def stratified_in_intervals(
    t0: torch.Tensor,
    t1: torch.Tensor,
    n_samples: int,
    *,
    perturb: bool,
    generator: torch.Generator | None = None,
    u: torch.Tensor | None = None,
) -> torch.Tensor:
    """Stratified samples [R, n] over the union of sorted, disjoint intervals [t0, t1] ([R, K]).

    The union is laid end to end, sampled like `stratified_samples` over its total length, and
    mapped back, so each interval gets samples in proportion to its length (empty ones none).
    u: as in `stratified_samples`.
    """
    lens = (t1 - t0).clamp(min=0)
    cum = torch.cumsum(lens, -1)
    u = stratified_samples(torch.zeros_like(cum[:, 0]), cum[:, -1], n_samples, perturb=perturb, generator=generator, u=u)
    k = torch.searchsorted(cum.contiguous(), u.contiguous(), right=True).clamp(max=lens.shape[1] - 1)
    return t0.gather(-1, k) + (u - (cum - lens).gather(-1, k))
