"""Volume-rendering helpers shared by every adapter: sampling, alpha compositing, rendered depth.

All functions take and return torch tensors on any device (they use the device of their inputs).
Callers holding numpy arrays (e.g. the ONNX adapter, whose onnxruntime outputs are numpy) wrap them
with `torch.from_numpy`, which is zero-copy on the CPU, and call these functions unchanged.

Conventions (semal_plugin.rays): ray directions have unit camera-z, so the ray parameter t is
z-depth and the rendered depth `sum_i w_i t_i` is z-depth, the paper's D(r) (Sec. III-B). Density is
per metre, so the spacing between samples is `delta_t * ||d||` (Semantic-NeRF's raw2outputs).
"""

from __future__ import annotations

import numpy as np
import torch

LAST_DELTA = 1e10  # NeRF / Semantic-NeRF: the last sample's interval reaches to infinity


def stratified_samples(
    near: torch.Tensor,
    far: torch.Tensor,
    n_samples: int,
    *,
    perturb: bool,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """NeRF's stratified sampling of t in [near, far], [R, S], sorted along each ray.

    near, far: [R]. The S points of `linspace(near, far, S)` define bins between midpoints (the first
    and last bins are half-width, as in NeRF); with perturb each sample is uniform in its bin,
    without it the samples are the linspace points themselves.
    """
    s = torch.linspace(0.0, 1.0, n_samples, device=near.device, dtype=near.dtype)
    t = near[:, None] + (far - near)[:, None] * s
    if not perturb or n_samples < 2:
        return t
    mids = 0.5 * (t[:, 1:] + t[:, :-1])
    lower = torch.cat([t[:, :1], mids], -1)
    upper = torch.cat([mids, t[:, -1:]], -1)
    u = torch.rand(t.shape, generator=generator, device=t.device, dtype=t.dtype)
    return lower + (upper - lower) * u


def sample_pdf(
    bins: torch.Tensor,
    weights: torch.Tensor,
    n_samples: int,
    *,
    deterministic: bool,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Importance samples [R, n] from the piecewise-constant pdf `weights` [R, B] on `bins` [R, B+1].

    NeRF's sample_pdf (inverse-transform sampling; +1e-5 on the weights keeps empty rays defined).
    deterministic: evenly spaced quantiles instead of uniform random ones (NeRF at test time).
    """
    weights = weights + 1e-5
    pdf = weights / weights.sum(-1, keepdim=True)
    cdf = torch.cumsum(pdf, -1)
    cdf = torch.cat([torch.zeros_like(cdf[:, :1]), cdf], -1)  # [R, B+1]
    shape = (cdf.shape[0], n_samples)
    if deterministic:
        u = torch.linspace(0.0, 1.0, n_samples, device=cdf.device, dtype=cdf.dtype).expand(shape)
    else:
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
    return torch.bmm(weights.unsqueeze(1), values).squeeze(1)


def render_depth(weights: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """D(r) = sum_i w_i t_i, [R]; z-depth because directions have unit camera-z (paper Sec. III-B)."""
    return (weights * t).sum(-1)


class OccupancyGrid:
    """A boolean voxel grid of where surfaces are, for depth-guided sampling.

    Built once from back-projected sensor depth (`from_points`) and dilated, so every observed
    surface sits inside an occupied shell a few voxels thick. `first_band` marches each ray through
    the grid and returns the t-interval of the first occupied run it meets; adapters place their
    samples there instead of spreading them over near..far.
    """

    def __init__(self, occupied: torch.Tensor, lo: torch.Tensor, voxel: float):
        self.occupied = occupied  # [X, Y, Z] bool
        self.lo = lo  # [3] world position of the grid corner
        self.voxel = float(voxel)  # edge length of the cubic voxels, metres

    @classmethod
    def from_points(
        cls, points: np.ndarray, resolution: int, dilation: int, margin: int = 2, device: torch.device | str = "cpu"
    ) -> "OccupancyGrid":
        """Voxelise points [P, 3]: `resolution` cells along the longest extent, cubic voxels,
        `margin` empty cells of padding around the bounds, then dilate by `dilation` voxels."""
        pts = torch.as_tensor(np.asarray(points, dtype=np.float32))
        lo, hi = pts.min(0).values, pts.max(0).values
        voxel = float((hi - lo).max()) / resolution
        voxel = max(voxel, 1e-6)
        lo = lo - margin * voxel
        dims = torch.ceil((hi - lo) / voxel).long() + margin + 1
        idx = ((pts - lo) / voxel).long()
        idx = torch.minimum(idx.clamp(min=0), dims - 1)
        occ = torch.zeros(tuple(dims.tolist()), dtype=torch.float32)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
        if dilation > 0:
            k = 2 * dilation + 1
            occ = torch.nn.functional.max_pool3d(occ[None, None], k, stride=1, padding=dilation)[0, 0]
        return cls(occ.bool().to(device), lo.to(device), voxel)

    def to(self, device: torch.device | str) -> "OccupancyGrid":
        return OccupancyGrid(self.occupied.to(device), self.lo.to(device), self.voxel)

    def state(self) -> dict:
        """Plain tensors for a checkpoint (bits packed: 8 voxels a byte)."""
        flat = self.occupied.flatten().cpu().numpy()
        return {
            "bits": torch.from_numpy(np.packbits(flat)),
            "shape": list(self.occupied.shape),
            "lo": self.lo.cpu(),
            "voxel": self.voxel,
        }

    @classmethod
    def from_state(cls, state: dict, device: torch.device | str) -> "OccupancyGrid":
        n = int(np.prod(state["shape"]))
        flat = np.unpackbits(state["bits"].numpy(), count=n).astype(bool)
        occ = torch.from_numpy(flat.reshape(state["shape"])).to(device)
        return cls(occ, state["lo"].to(device), state["voxel"])

    @property
    def bounds(self) -> torch.Tensor:
        """[2, 3] world-space corners of the grid."""
        dims = torch.tensor(self.occupied.shape, device=self.lo.device, dtype=self.lo.dtype)
        return torch.stack([self.lo, self.lo + dims * self.voxel])

    def first_band(
        self,
        origins: torch.Tensor,
        dirs: torch.Tensor,
        near: float,
        far: float,
        step: float = 0.5,
        chunk: int = 4096,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(t0, t1, hit), each [R]: the first occupied run along each ray, within [near, far].

        The grid is probed every `step` voxels (metric length), so an occupied shell at least two
        probes thick along the ray is never skipped; with a dilation of one voxel every surface shell
        is three voxels thick. Where a ray meets nothing, hit is False and (t0, t1) = (near, far).
        """
        if len(origins) == 0:
            empty = origins.new_zeros(0)
            return empty, empty.clone(), empty.bool()
        parts = [self._first_band(origins[i : i + chunk], dirs[i : i + chunk], near, far, step) for i in range(0, len(origins), chunk)]
        t0, t1, hit = (torch.cat(x) for x in zip(*parts))
        return t0, t1, hit

    def _first_band(self, o, d, near, far, step):
        dims = self.occupied.shape
        a = (o - self.lo) / self.voxel  # ray origin and direction in voxel units
        b = d / self.voxel
        # Slab intersection with the grid box [0, dims] gives each ray's span inside the grid.
        hi = torch.tensor(dims, device=o.device, dtype=o.dtype)
        inv = 1.0 / torch.where(b.abs() < 1e-12, torch.full_like(b, 1e-12), b)
        ta, tb = (0.0 - a) * inv, (hi - a) * inv
        t_in = torch.minimum(ta, tb).amax(-1).clamp(min=near)
        t_out = torch.maximum(ta, tb).amin(-1).clamp(max=far)
        dt = step / b.norm(dim=-1)  # t-increment of one probe
        n_probe = ((t_out - t_in) / dt).clamp(min=0).ceil()
        m = int(n_probe.max().item()) if len(o) else 0
        if m == 0:
            full = torch.full_like(t_in, near), torch.full_like(t_in, far)
            return full[0], full[1], torch.zeros_like(t_in, dtype=torch.bool)
        k = torch.arange(m, device=o.device, dtype=o.dtype)
        t = t_in[:, None] + (k + 0.5) * dt[:, None]  # [R, M] probe centres
        p = (a[:, None, :] + t[..., None] * b[:, None, :]).long()
        for ax in range(3):
            p[..., ax].clamp_(0, dims[ax] - 1)
        lin = (p[..., 0] * dims[1] + p[..., 1]) * dims[2] + p[..., 2]
        occ = self.occupied.flatten()[lin] & (k[None, :] < n_probe[:, None])
        hit = occ.any(-1)
        first = occ.to(torch.uint8).argmax(-1)
        # End of the first run: the first unoccupied probe after `first` (or the last probe).
        after = ~occ & (k[None, :] >= first[:, None])
        has_end = after.any(-1)
        end = torch.where(has_end, after.to(torch.uint8).argmax(-1), torch.full_like(first, m))
        t0 = t_in + first.to(o.dtype) * dt
        t1 = t_in + end.to(o.dtype) * dt
        t0 = torch.where(hit, t0.clamp(min=near), torch.full_like(t0, near))
        t1 = torch.where(hit, t1.clamp(max=far), torch.full_like(t1, far))
        return t0, t1, hit
