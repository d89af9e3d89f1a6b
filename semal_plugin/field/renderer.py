"""Volume rendering of point networks: `VolumetricConfig` and `VolumetricRenderer`.

The renderer samples each ray (stratified near..far, or inside the occupied bands of an
`OccupancyGrid` built from sensor depth), evaluates a coarse and optionally a fine point network,
and composites colour, logits and depth (paper Sec. III-B). It knows nothing of training: a field
that only renders (the `onnx` adapter) subclasses it alone; `VolumetricField` adds training and
checkpoints.

The point network contract: `forward(points [R,S,3], viewdirs [R,3]) -> (raw_sigma [R,S],
rgb [R,S,3] in [0,1], logits [R,S,C])`; `points` are world coordinates, `viewdirs` unit vectors,
one per ray. The renderer adds sigma noise while training and applies
`config.density_activation` (relu: Semantic-NeRF).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..geometry.rays import pixel_rays, ray_points
from ..scene import Scene
from .base import FieldConfig, FieldModel, RenderOutput
from .occupancy import OccupancyGrid
from .sampling import alpha_weights, composite, render_depth, sample_pdf, stratified_in_intervals, stratified_samples


@dataclass(frozen=True)
class VolumetricConfig(FieldConfig):
    """Sampling and training options; the defaults are Semantic-NeRF's (the `semantic_nerf`
    adapter's docstring lists them). Every CPU departure is a named option, off by default."""

    # Optimisation: Adam 5e-4, lr = lr * lr_decay_rate ** (step / lr_decay_steps), 1024 rays a step.
    steps: int = 100_000
    rays_per_step: int = 1024
    images_per_step: int = 1  # 1: all rays of a step from ONE random training image (paper); 0: any pixel
    lr: float = 5e-4
    lr_decay_rate: float = 0.1
    lr_decay_steps: int = 250_000
    semantic_weight: float = 0.04  # loss = MSE_c + MSE_f + 0.04 (CE_c + CE_f)
    # Sampling: 64 stratified coarse + 128 importance fine samples, a separate fine network.
    n_coarse: int = 64
    n_fine: int = 128
    sigma_noise_std: float = 1.0  # added to raw density while training
    density_activation: Literal["relu", "softplus", "exp"] = "relu"
    # CPU departures (all off by default = faithful).
    depth_guided: bool = False  # sample only occupied runs of a sensor-depth grid (OccupancyGrid)
    grid_resolution: int = 128  # voxels along the longest scene extent
    grid_dilation: int = 1  # voxels of dilation around observed surface points
    grid_runs: int = 2  # occupied runs per ray that share the samples (2: rays grazing a silhouette)
    depth_weight: float = 0.0  # weight of the L1 loss between rendered and sensor depth (metres)
    labelled_ray_fraction: float = 0.0  # share of every batch drawn from labelled pixels
    class_balanced: bool = False  # draw those labelled rays class-uniformly (rare classes)
    # Colour-gated semantic smoothness (ours; README, "Sparse labels in the hash grid"): the weight
    # of sum_r g_r |p(x_r) - p(x_r + e_r)|^2 / rays over the rays of unlabelled pixels, p the class
    # distribution at a point, x_r the ray's expected surface point (rendered depth, detached),
    # e_r ~ N(0, smoothness_radius^2 I), g_r = exp(-|rgb(x_r) - rgb(x_r + e_r)|^2 /
    # smoothness_colour_tau) (detached): sparse labels spread along surfaces of like colour, the
    # colour field being trained on every pixel; labelled rays have the cross-entropy instead.
    semantic_smoothness: float = 0.0
    smoothness_radius: float = 0.15  # scene units (metres in the built-in room, Replica, ScanNet)
    smoothness_colour_tau: float = 0.01
    # Engineering: these bound memory or pick kernels; they do not change what is computed.
    chunk_samples: int = 1 << 18  # point-network evaluations per rendering chunk
    # Forward/backward each step's rays in chunks of about this many network evaluations, with
    # gradients accumulated (the same loss and gradient). 0 = auto: 2^14 on the CPU (README,
    # "Measured on a 2-core CPU"), the whole batch on a GPU.
    train_chunk_samples: int = 0
    # torch.compile each training chunk (field.trainer.chunk_loss) with static shapes: the same loss
    # and gradients to float32 rounding, in fewer, fused kernels; eager, with a warning, where
    # compilation fails. Rendering stays eager.
    compile: bool = False
    # Gradients of the rendered and per-sample outputs below float32's normal range (2^-126) set
    # to 0 while training. Softmax cross-entropy underflows into such denormals once logits are
    # confident, and x86 kernels that touch them run many times slower (flush-to-zero is a
    # per-thread CPU mode that torch's intra-op threads do not get); no gradient changes by more
    # than 1.2e-38. The default optimiser (FlatAdam) flushes Adam's moments below it too: the first
    # moment of a weight whose gradient stays 0 decays into that range.
    flush_denormal_grads: bool = False
    # Point network under bfloat16 autocast: "auto" = only where bf16 is native and so faster than
    # float32 (CPUs with AMX, CUDA GPUs with bf16 tensor cores: native_bf16), else float32.
    # Compositing and losses stay float32.
    mixed_precision: Literal["off", "bf16", "auto"] = "off"


def activate_density(raw: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "relu":
        return F.relu(raw)
    if kind == "softplus":
        return F.softplus(raw)
    return torch.exp(raw.clamp(max=15.0))  # "exp": instant-NGP style, clamped against overflow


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
    AMX: ~1/4 of it; README, "Measured on a 2-core CPU"), so nothing else counts as native."""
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


def linear_flops(module: nn.Module) -> int:
    """Forward FLOPs of one sample through every nn.Linear of a module: sum of 2*in*out."""
    return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, nn.Linear))


def scene_points(scene: Scene, frames: np.ndarray, max_points: int = 4_000_000) -> np.ndarray | None:
    """World points back-projected from the sensor depth of `frames` ([P,3] float32), or None.
    A regular pixel stride keeps at most ~max_points points."""
    if scene.depths is None:
        return None
    w, h = scene.image_size
    stride = max(1, int(np.ceil(np.sqrt(len(frames) * w * h / max_points))))
    v, u = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    out = []
    for f in frames:
        z = scene.depths[f][v, u].ravel()
        ok = z > 0
        if not ok.any():
            continue
        o, d = pixel_rays(scene.intrinsics[f], scene.poses[f], u.ravel()[ok], v.ravel()[ok])
        out.append(ray_points(o, d, z[ok]))
    return np.concatenate(out).astype(np.float32) if out else None


def scene_bounds(scene: Scene, frames: np.ndarray, points: np.ndarray | None) -> np.ndarray:
    """[2, 3] world box of the scene: observed points when there is depth, else every frame's view
    frustum cut at `far` (corner rays), which is loose but always contains the visible scene."""
    if points is not None and len(points):
        return np.stack([points.min(0), points.max(0)]).astype(np.float32)
    w, h = scene.image_size
    pts = []
    for f in frames:
        o, d = pixel_rays(scene.intrinsics[f], scene.poses[f], np.array([0, w - 1, 0, w - 1]), np.array([0, 0, h - 1, h - 1]))
        pts += [o, o + d * scene.near, o + d * scene.far]
    pts = np.concatenate(pts)
    return np.stack([pts.min(0), pts.max(0)]).astype(np.float32)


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
        """Forward MLP FLOPs of one ray through every pass (bench's FLOP rate). A network may
        define flops_per_sample() and flops_per_ray(); otherwise every nn.Linear counts per sample."""

        def per(net, n):
            s = net.flops_per_sample() if hasattr(net, "flops_per_sample") else linear_flops(net)
            r = net.flops_per_ray() if hasattr(net, "flops_per_ray") else 0
            return n * s + r

        c, f = self.config.n_coarse, self.config.n_fine
        return per(self.coarse, c) + (per(self.fine, c + f) if self.fine is not None else 0)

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
