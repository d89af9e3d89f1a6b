"""Volume rendering of point networks: `VolumetricConfig` and `VolumetricRenderer`.

The renderer samples each ray (stratified near..far, or inside the occupied bands of an
`OccupancyGrid` built from sensor depth), evaluates a coarse and optionally a fine point network,
and composites colour, logits and depth (paper Sec. III-B). It knows nothing of training: a field
that only renders (the `onnx` adapter) subclasses it alone; `VolumetricField` adds training and
checkpoints.

The point network contract: `forward(points [R,S,3], viewdirs [R,3]) -> (raw_sigma [R,S],
rgb [R,S,3] in [0,1], logits [R,S,C])`; `points` are world coordinates, `viewdirs` unit vectors,
one per ray. The renderer adds sigma noise while training and applies
`config.density_activation` (relu: Semantic-NeRF). The precision the networks run in and the
flushing of denormal gradients come from field/performance.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .base import FieldConfig, FieldModel, RenderOutput
from .occupancy import OccupancyGrid
from .performance import FlushDenormalGrad, forward_flops_per_ray, use_bf16
from .sampling import alpha_weights, composite, render_depth, sample_pdf, stratified_in_intervals, stratified_samples


@dataclass(frozen=True)
class VolumetricConfig(FieldConfig):
    """The options of a `VolumetricField`, in four groups: sampling, optimisation, loss and
    performance. The groups are comments, not nested configs: every option stays
    `--model-config.NAME`, as the config.json of existing run directories stores it. The defaults
    are Semantic-NeRF's as the paper trains it (Sec. IV-B; the `semantic_nerf` adapter's docstring
    lists them); every CPU departure is a named option, off by default
    (docs/departures.md#cpu-presets). Each field's docstring is its `--help` text, one line."""

    # Sampling: where along each ray the point networks are evaluated, and how density is read.
    n_coarse: int = 64
    """samples a ray for the coarse network: stratified over near..far, or within the occupied runs when depth-guided (the paper: 64)"""
    n_fine: int = 128
    """importance samples a ray for a separate fine network (NeRF's hierarchical sampling); 0 = no fine network (the paper: 128)"""
    sigma_noise_std: float = 1.0
    """std of the Gaussian noise added to raw density while training (the paper: 1)"""
    density_activation: Literal["relu", "softplus", "exp"] = "relu"
    """raw density to sigma: relu (the paper), softplus (cannot start dead without noise), exp (Instant-NGP, clamped)"""
    depth_guided: bool = False
    """sample only the occupied runs of an occupancy grid, from sensor depth or learned (grid_source; docs/departures.md#depth-guided-sampling; the paper: off)"""
    # What a config stored before an option existed meant by its absence (field.checkpoint.config_from_dict):
    # runs and checkpoints from before the learned grid sampled as grid_source="depth" does.
    STORED_DEFAULTS: ClassVar[dict] = {"grid_source": "depth"}
    grid_source: Literal["auto", "depth", "learned"] = "auto"
    """where the occupancy grid comes from: depth = built once from sensor depth, learned = from the field's density while it trains (Instant-NGP's density grid, docs/departures.md#learned-occupancy), auto = depth where the scene has it, else learned"""
    grid_resolution: int = 128
    """occupancy grid: voxels along the longest scene extent (2..1024)"""
    grid_dilation: int = 1
    """occupancy grid: voxels of dilation around the observed surface points (or the learned occupied cells)"""
    grid_runs: int = 2
    """occupied runs along a ray that share its samples (2: rays grazing a silhouette)"""
    grid_warmup: int = 256
    """learned grid: steps of stratified samples over near..far before its first update (Instant-NGP: 256)"""
    grid_update_every: int = 16
    """learned grid: steps between its updates (Instant-NGP: 16)"""
    grid_update_share: float = 0.5
    """learned grid: share of the visible cells an update after the first evaluates, half uniformly, half among the occupied (Instant-NGP: 1/2)"""
    grid_decay: float = 0.95
    """learned grid: decay of every cell's density at each update (Instant-NGP: 0.95)"""
    grid_opacity: float = 0.01
    """learned grid: a cell is occupied where one voxel's length of ray is at least this opaque, or its density above the mean (Instant-NGP: 0.01)"""

    # Optimisation: Adam at lr * lr_decay_rate ** (step / lr_decay_steps); the rays a step draws.
    steps: int = 100_000
    """optimisation steps of a fit, i.e. of each round's training (the paper: 100,000)"""
    rays_per_step: int = 1024
    """rays a step (the paper: 1024)"""
    images_per_step: int = 1
    """random training images a step's rays come from; 0 = any pixel of any training image (the paper: 1)"""
    labelled_ray_fraction: float = 0.0
    """share of every step's rays drawn from labelled pixels (the paper: 0, rays drawn regardless of labels)"""
    class_balanced: bool = False
    """draw those labelled rays uniformly over their classes, so that rare classes do not starve (the paper: off)"""
    lr: float = 5e-4
    """Adam's learning rate at step 0 (the paper: 5e-4)"""
    lr_decay_rate: float = 0.1
    """the learning rate decays by this factor every lr_decay_steps steps, continuously (the paper: 0.1)"""
    lr_decay_steps: int = 250_000
    """steps over which the learning rate decays by lr_decay_rate (the paper: 250,000)"""

    # Loss: MSE_c + MSE_f + semantic_weight (CE_c + CE_f), plus the terms the presets add.
    semantic_weight: float = 0.04
    """weight of the cross-entropy on labelled rays: MSE_c + MSE_f + w (CE_c + CE_f) (the paper: 0.04)"""
    depth_weight: float = 0.0
    """weight of the L1 loss between rendered and sensor depth, in metres (the paper: 0, no depth loss)"""
    # The colour-gated smoothness prior (ours; docs/departures.md#sparse-labels-in-the-hash-grid):
    # semantic_smoothness x sum_r g_r |p(x_r) - p(x_r + e_r)|^2 / rays over the rays of unlabelled
    # pixels, p the class distribution at a point, x_r the ray's expected surface point (rendered
    # depth, detached), e_r ~ N(0, smoothness_radius^2 I), g_r = exp(-|rgb(x_r) - rgb(x_r + e_r)|^2
    # / smoothness_colour_tau) (detached): sparse labels spread along surfaces of like colour, the
    # colour field being trained on every pixel; labelled rays have the cross-entropy instead.
    semantic_smoothness: float = 0.0
    """weight of the colour-gated smoothness prior on unlabelled rays (ours; docs/departures.md#sparse-labels-in-the-hash-grid)"""
    smoothness_radius: float = 0.15
    """smoothness prior: std of the jitter around a ray's surface point, in scene units (metres in the built-in room, Replica, ScanNet)"""
    smoothness_colour_tau: float = 0.01
    """smoothness prior: colour tolerance tau of its gate exp(-|rgb(x) - rgb(x + e)|^2 / tau)"""

    # Performance: these bound memory or pick kernels and precision; they do not change what is
    # computed beyond float32 rounding (bf16 where chosen). The code: field/performance.py,
    # field/compiled.py, field/flat_adam.py; the figures: docs/performance.md#what-made-training-faster.
    chunk_samples: int = 1 << 18
    """point-network evaluations per rendering chunk"""
    train_chunk_samples: int = 0
    """point-network evaluations per training chunk, gradients accumulated over a step's chunks; 0 = auto: 2^14 on the CPU, a whole step on a GPU"""
    compile: bool = False
    """torch.compile the training step (the same loss and gradients to float32 rounding, fused kernels); eager, with a warning, where compiling fails"""
    # Softmax cross-entropy underflows into float32 denormals once logits are confident, and x86
    # kernels that touch them run many times slower (flush-to-zero is a per-thread CPU mode that
    # torch's intra-op threads do not get); no gradient changes by more than 1.2e-38. The default
    # optimiser (FlatAdam) flushes Adam's moments too: the first moment of a weight whose gradient
    # stays 0 decays into that range.
    flush_denormal_grads: bool = False
    """set float32 denormal gradients (below 2^-126) and Adam moments to 0 while training, which x86 kernels run many times slower on"""
    mixed_precision: Literal["off", "bf16", "auto"] = "off"
    """point networks under bfloat16 autocast: auto = only where bf16 is native (AMX CPUs, CUDA bf16 tensor cores), else float32 (docs/performance.md#precision)"""


def activate_density(raw: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "relu":
        return F.relu(raw)
    if kind == "softplus":
        return F.softplus(raw)
    return torch.exp(raw.clamp(max=15.0))  # "exp": instant-NGP style, clamped against overflow


BAND_BLOCK = 1 << 16  # rays per occupancy-grid march when rendering (render_rays)


class VolumetricRenderer(FieldModel):
    """Renders rays through `coarse` (and `fine`) point networks; see the module docstring."""

    config_class = VolumetricConfig

    def __init__(
        self,
        config: VolumetricConfig,
        num_classes: int,
        near: float,
        far: float,
        bounds: np.ndarray,
        grid: OccupancyGrid | None,
        device: torch.device,
        coarse: nn.Module,
        fine: nn.Module | None,
        seed: int = 0,
    ):
        self.config = config
        self.num_classes = int(num_classes)
        self.near, self.far = float(near), float(far)
        self.bounds = torch.as_tensor(np.asarray(bounds, dtype=np.float32))  # [2, 3] world box (CPU)
        self._device = torch.device(device)
        self.grid = grid.to(self._device) if grid is not None else None
        self.coarse = coarse.to(self._device)
        self.fine = fine.to(self._device) if fine is not None else None
        self.seed = int(seed)
        self._gen = torch.Generator(device=self._device)  # sampling noise: seeded, reproducible
        self._gen.manual_seed(self.seed)
        self._bf16 = use_bf16(config.mixed_precision, self._device)

    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def precision(self) -> str:
        """What the point networks compute in: "bf16" (autocast) or "fp32" (config.mixed_precision)."""
        return "bf16" if self._bf16 else "fp32"

    @property
    def networks(self) -> dict[str, nn.Module]:
        return {"coarse": self.coarse} | ({"fine": self.fine} if self.fine is not None else {})

    @property
    def samples_per_ray(self) -> int:
        """Point-network evaluations per ray: coarse, plus coarse + fine for the fine network (NeRF)."""
        c = self.config.n_coarse
        return c + (c + self.config.n_fine if self.fine is not None else 0)

    def forward_flops_per_ray(self) -> float:
        """Forward MLP FLOPs of one ray through every pass (bench's FLOP rate; field/performance.py)."""
        return forward_flops_per_ray(self)

    def train_draws(self, n_rays: int) -> dict[str, torch.Tensor]:
        """The random numbers a training pass over `n_rays` rays consumes, from the field's seeded
        generator and in the order the passes use them: the coarse bins' offsets, the coarse
        density noise, the fine quantiles, the fine density noise. With them drawn first, a
        training chunk is a pure function of its tensors, which torch.compile can trace."""
        cfg, g, dev = self.config, self._gen, self._device
        out = {}
        if cfg.n_coarse >= 2:
            out["coarse_bins"] = torch.rand((n_rays, cfg.n_coarse), generator=g, device=dev)
        if cfg.sigma_noise_std > 0:
            out["coarse_noise"] = torch.randn((n_rays, cfg.n_coarse), generator=g, device=dev) * cfg.sigma_noise_std
        if self.fine is not None:
            out["fine_quantiles"] = torch.rand((n_rays, cfg.n_fine), generator=g, device=dev)
            if cfg.sigma_noise_std > 0:
                out["fine_noise"] = (
                    torch.randn((n_rays, cfg.n_coarse + cfg.n_fine), generator=g, device=dev) * cfg.sigma_noise_std
                )
        if cfg.semantic_smoothness > 0:
            out["smoothness_jitter"] = torch.randn((n_rays, 3), generator=g, device=dev) * cfg.smoothness_radius
        return out

    def evaluate_points(self, net: nn.Module, pts: torch.Tensor, viewdirs: torch.Tensor):
        """A point network on points [R, S, 3] (bf16 autocast where the config chose it): float32
        (raw density [R, S], rgb [R, S, 3], logits [R, S, C])."""
        with torch.autocast(self._device.type, dtype=torch.bfloat16, enabled=self._bf16):
            raw, rgb, logits = net(pts, viewdirs)
        return raw.float(), rgb.float(), logits.float()

    def _eval(self, net, t, origins, dirs, viewdirs, norms, train, noise):
        pts = origins[:, None, :] + t[..., None] * dirs[:, None, :]
        raw, rgb, logits = self.evaluate_points(net, pts, viewdirs)
        # Density contiguous: networks often return a column of a wider output (a strided view),
        # which every per-sample kernel below would otherwise read element by element.
        raw = raw.contiguous()
        if noise is not None:
            raw = raw + noise
        flush = train and self.config.flush_denormal_grads and torch.is_grad_enabled()
        if flush:
            raw, rgb, logits = (FlushDenormalGrad.apply(v) for v in (raw, rgb, logits))
        w = alpha_weights(activate_density(raw, self.config.density_activation), t, norms)
        out = {"t": t, "weights": w, "rgb": composite(w, rgb), "logits": composite(w, logits), "depth": render_depth(w, t)}
        if flush:
            out["rgb"], out["logits"] = FlushDenormalGrad.apply(out["rgb"]), FlushDenormalGrad.apply(out["logits"])
        return out

    def passes(self, origins: torch.Tensor, dirs: torch.Tensor, train: bool, band=None, draws=None) -> list[dict]:
        """Coarse pass and, with a fine network, the fine pass over coarse + importance samples (NeRF).
        band: precomputed (t0, t1) [R, runs] of the occupancy grid for these rays (training pixels).
        draws: a training pass's random numbers (train_draws), drawn here when None."""
        cfg = self.config
        if train and draws is None:
            draws = self.train_draws(len(origins))
        draws = draws if train else {}
        norms = dirs.norm(dim=-1)
        viewdirs = dirs / norms[:, None]
        u = draws.get("coarse_bins")
        if self.grid is not None:
            t0, t1 = band if band is not None else self.grid.bands(origins, dirs, self.near, self.far, cfg.grid_runs)[:2]
            t = stratified_in_intervals(t0, t1, cfg.n_coarse, perturb=train, u=u)
        else:
            t0 = torch.full_like(norms, self.near)
            t1 = torch.full_like(norms, self.far)
            t = stratified_samples(t0, t1, cfg.n_coarse, perturb=train, u=u)
        out = [self._eval(self.coarse, t, origins, dirs, viewdirs, norms, train, draws.get("coarse_noise"))]
        if self.fine is not None:
            w = out[0]["weights"].detach()
            mids = 0.5 * (t[:, 1:] + t[:, :-1])
            t_f = sample_pdf(mids, w[:, 1:-1], cfg.n_fine, deterministic=not train, u=draws.get("fine_quantiles"))
            t_all, _ = torch.sort(torch.cat([t, t_f.detach()], -1), -1)
            out.append(self._eval(self.fine, t_all, origins, dirs, viewdirs, norms, train, draws.get("fine_noise")))
        return out

    def render_rays(self, origins: torch.Tensor, directions: torch.Tensor) -> RenderOutput:
        parts: dict[str, list[torch.Tensor]] = {"rgb": [], "logits": [], "depth": []}
        chunk = max(1, self.config.chunk_samples // self.samples_per_ray)
        # The grid's bands are found for up to BAND_BLOCK rays at a time, then sliced per network
        # chunk: the march costs per step, not per ray, so small calls would pay it many times.
        block = max(chunk, BAND_BLOCK) if self.grid is not None else chunk
        with torch.inference_mode():
            for j in range(0, len(origins), block):
                ob = origins[j : j + block].to(self._device, torch.float32)
                db = directions[j : j + block].to(self._device, torch.float32)
                band = self.grid.bands(ob, db, self.near, self.far, self.config.grid_runs)[:2] if self.grid is not None else None
                for i in range(0, len(ob), chunk):
                    cut = None if band is None else (band[0][i : i + chunk], band[1][i : i + chunk])
                    last = self.passes(ob[i : i + chunk], db[i : i + chunk], train=False, band=cut)[-1]
                    for k in parts:
                        parts[k].append(last[k])
        if not parts["depth"]:
            z = torch.zeros(0, device=self._device)
            return RenderOutput(logits=z.reshape(0, self.num_classes), depth=z, rgb=z.reshape(0, 3))
        cat = {k: torch.cat(v) for k, v in parts.items()}
        return RenderOutput(logits=cat["logits"], depth=cat["depth"], rgb=cat["rgb"])
