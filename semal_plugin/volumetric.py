"""The shared training loop and renderer for volumetric semantic fields (`VolumetricField`).

An adapter that is "a point network + NeRF volume rendering" plugs in by subclassing:

    @dataclass(frozen=True)
    class MyConfig(VolumetricConfig):          # network options; inherit sampling/training ones
        width: int = 64

    class MyField(VolumetricField):
        name = "my_field"
        config_class = MyConfig
        preset_configs = {"tiny": MyConfig(...), "fast": MyConfig(...), "paper": MyConfig(...)}

        def build_network(self) -> nn.Module:  # called once per network (coarse, and fine if any)
            return MyNet(self.config, self.num_classes, self.bounds)

- Presets are named instances of the config dataclass; `FieldModel.presets` is derived from the keys
  of `preset_configs`. `create(scene, preset, device, seed, config=None)` takes a preset name or an
  explicit config (e.g. `dataclasses.replace(MyField.preset_configs["fast"], steps=10)`).
- The point network contract: `forward(points [R,S,3], viewdirs [R,3]) -> (raw_sigma [R,S],
  rgb [R,S,3] in [0,1], logits [R,S,C])`; `points` are world coordinates (normalise inside the net,
  e.g. with `self.bounds`, [2,3] world box known before `build_network` runs), `viewdirs` unit
  vectors, one per ray. The base adds sigma noise (training) and applies
  `config.density_activation` (relu: Semantic-NeRF). A network may define `flops_per_sample()`
  and `flops_per_ray()` (per-ray work such as a view-direction layer); otherwise 2*in*out of every
  nn.Linear is counted per sample (used by bench_fields).
- Optional hook: `make_optimizer(params)` (default: Adam at config.lr; a param group may carry
  "lr_scale", which the lr schedule multiplies in).
- The base owns: ray sampling from the training frames (seeded torch.Generator: same seed, same
  weights on the CPU), stratified + importance sampling, depth-guided sampling through an
  `OccupancyGrid`, compositing, losses, the lr schedule, the rich progress bar, chunked
  rendering, checkpoints (`save`/`load`) and `export_onnx`.

Faithful Semantic-NeRF behaviour (REFERENCE.md "Semantic-NeRF") is what the config defaults give;
every CPU-friendly departure is a named option that is off by default:
`depth_guided` (samples only in the first `grid_runs` occupied runs of a grid built once from the
training frames' sensor depth, falling back to near..far where a ray meets nothing; scenes without
depth fall back to plain stratified sampling), `depth_weight` (L1 loss to sensor depth),
`labelled_ray_fraction` and `class_balanced` (labelled rays in every batch, optionally drawn
class-uniformly), `images_per_step` (1 = ONE random image per step as in the paper, 0 = any
training pixel), `density_activation` and `mixed_precision`. `train_chunk_samples` and
`chunk_samples` only bound memory; they do not change what is computed.

Checkpoints are one torch.save file: config, num_classes, near/far, bounds, the packed occupancy
grid, the networks' state_dicts, the step and the seed. Scene-dependent state (grid, bounds) is
built in `create` from the scene's training frames and travels with the checkpoint.
"""

from __future__ import annotations

import functools
import json
import time
import warnings
from abc import abstractmethod
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .errors import InputError
from .field import FieldModel, RenderOutput, TrainStats
from .rays import pixel_rays
from .rendering import (
    OccupancyGrid,
    alpha_weights,
    composite,
    render_depth,
    sample_pdf,
    stratified_in_intervals,
    stratified_samples,
)
from .scene import Scene

CHECKPOINT_FORMAT = "semal_plugin.volumetric/1"


@dataclass(frozen=True)
class VolumetricConfig:
    """Training and sampling options; the defaults are Semantic-NeRF's (REFERENCE.md)."""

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
    # Engineering.
    image_width: int = 320  # working width the preset is meant for (the controller may resize to it)
    chunk_samples: int = 1 << 18  # point-network evaluations per rendering chunk (bounds memory)
    # Forward/backward each step's rays in chunks of about this many network evaluations, with
    # gradients accumulated (the same loss and gradient): cache-sized activations on a CPU run ~2x
    # faster and in a third of the memory. 0 = auto: 2^14 on the CPU, the whole batch on a GPU.
    train_chunk_samples: int = 0
    compile: bool = False  # torch.compile the point network (silent fallback to eager)
    # Point network under bfloat16 autocast: "auto" = where the hardware has fast bf16 matmuls
    # (CPUs with AMX, CUDA GPUs with bf16), else float32. Compositing and losses stay float32.
    mixed_precision: Literal["off", "bf16", "auto"] = "off"


def scene_points(scene: Scene, frames: np.ndarray, max_points: int = 4_000_000) -> np.ndarray | None:
    """World points back-projected from the sensor depth of `frames` ([P,3] float32), or None.

    A regular pixel stride keeps at most ~max_points points; `o + z d` is the point because ray
    directions have unit camera-z (semal_plugin.rays).
    """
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
        out.append(o + d * z[ok, None])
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


def linear_flops(module: nn.Module) -> int:
    """Forward FLOPs of one sample through every nn.Linear of a module: sum of 2*in*out."""
    return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, nn.Linear))


def activate_density(raw: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "relu":
        return F.relu(raw)
    if kind == "softplus":
        return F.softplus(raw)
    return torch.exp(raw.clamp(max=15.0))  # "exp": instant-NGP style, clamped against overflow


def _use_bf16(mode: str, device: torch.device) -> bool:
    if mode != "auto":
        return mode == "bf16"
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)  # private in torch 2.x; absent = no
    return device.type == "cpu" and callable(amx) and bool(amx())


class _Batch:
    """One step's rays and targets (all tensors on the field's device)."""

    __slots__ = ("origins", "dirs", "rgb", "labels", "depth", "band")

    def __init__(self, origins, dirs, rgb, labels, depth, band):
        self.origins, self.dirs, self.rgb, self.labels, self.depth = origins, dirs, rgb, labels, depth
        self.band = band  # (t0, t1) per ray from the occupancy grid, or None


class _TrainingData:
    """The training frames on the device, and the ray samplers over them."""

    def __init__(self, scene: Scene, labels: np.ndarray, device: torch.device, grid: OccupancyGrid | None, runs: int):
        ids = scene.train_ids
        n, h, w = labels.shape
        if n != len(ids) or (w, h) != scene.image_size:
            raise ValueError(f"labels {labels.shape} do not match {len(ids)} training frames of {scene.image_size}")
        self.n, self.h, self.w = n, h, w
        self.images = torch.from_numpy(np.ascontiguousarray(scene.images[ids])).to(device).reshape(-1, 3)
        self.labels = torch.from_numpy(labels.astype(np.int64)).to(device).reshape(-1)
        self.depths = None
        if scene.depths is not None:
            self.depths = torch.from_numpy(scene.depths[ids].astype(np.float32)).to(device).reshape(-1)
        self.K = torch.from_numpy(scene.intrinsics[ids].astype(np.float32)).to(device)
        self.c2w = torch.from_numpy(scene.poses[ids].astype(np.float32)).to(device)
        # Labelled pixels grouped by class, for labelled / class-balanced ray draws.
        flat = torch.nonzero(self.labels >= 0).squeeze(1)
        cls = self.labels[flat]
        order = torch.argsort(cls, stable=True)
        self.labelled = flat[order]
        counts = torch.bincount(cls, minlength=1) if len(cls) else torch.zeros(1, dtype=torch.long, device=device)
        self.class_counts = counts[counts > 0]
        starts = torch.cumsum(counts, 0) - counts
        self.class_starts = starts[counts > 0]
        # Depth-guided sampling: the grid band of every training pixel, found once per fit.
        self.band = None
        if grid is not None:
            all_px = torch.arange(n * h * w, device=device)
            t0, t1 = [], []
            for i in range(0, len(all_px), 1 << 16):
                o, d = self.rays(all_px[i : i + (1 << 16)])
                a, b, _ = grid.bands(o, d, scene.near, scene.far, runs)
                t0.append(a)
                t1.append(b)
            self.band = torch.cat(t0), torch.cat(t1)

    def rays(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rays through flat pixel indices (frame * H * W + v * W + u), pixel centres at +0.5."""
        f = flat // (self.h * self.w)
        pix = flat % (self.h * self.w)
        v = (pix // self.w).to(torch.float32) + 0.5
        u = (pix % self.w).to(torch.float32) + 0.5
        K = self.K[f]
        cam = torch.stack([(u - K[:, 0, 2]) / K[:, 0, 0], (v - K[:, 1, 2]) / K[:, 1, 1], torch.ones_like(u)], -1)
        c2w = self.c2w[f]
        dirs = torch.einsum("rij,rj->ri", c2w[:, :3, :3], cam)
        return c2w[:, :3, 3].contiguous(), dirs

    def sample(self, cfg: VolumetricConfig, gen: torch.Generator) -> _Batch:
        dev = self.labels.device
        r = cfg.rays_per_step
        n_lab = int(round(cfg.labelled_ray_fraction * r)) if len(self.labelled) else 0
        n_any = r - n_lab
        hw = self.h * self.w
        if cfg.images_per_step > 0:
            k = min(cfg.images_per_step, n_any) if n_any else 0
            frames = torch.randint(self.n, (k,), generator=gen, device=dev)
            frames = frames.repeat_interleave(-(-n_any // max(k, 1)))[:n_any]
            flat = frames * hw + torch.randint(hw, (n_any,), generator=gen, device=dev)
        else:
            flat = torch.randint(self.n * hw, (n_any,), generator=gen, device=dev)
        if n_lab:
            if cfg.class_balanced:
                c = torch.randint(len(self.class_counts), (n_lab,), generator=gen, device=dev)
                u = torch.rand(n_lab, generator=gen, device=dev)
                pos = self.class_starts[c] + (u * self.class_counts[c]).long().clamp(max=self.class_counts[c] - 1)
            else:
                pos = torch.randint(len(self.labelled), (n_lab,), generator=gen, device=dev)
            flat = torch.cat([flat, self.labelled[pos]])
        o, d = self.rays(flat)
        depth = self.depths[flat] if self.depths is not None else None
        band = (self.band[0][flat], self.band[1][flat]) if self.band is not None else None
        return _Batch(o, d, self.images[flat].to(torch.float32) / 255.0, self.labels[flat], depth, band)


class VolumetricField(FieldModel):
    """FieldModel for point networks rendered with NeRF volume rendering (see the module docstring)."""

    config_class: ClassVar[type[VolumetricConfig]] = VolumetricConfig
    preset_configs: ClassVar[dict[str, VolumetricConfig]] = {}

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if "preset_configs" in cls.__dict__:
            cls.presets = tuple(cls.preset_configs)

    def __init__(
        self,
        config: VolumetricConfig,
        num_classes: int,
        near: float,
        far: float,
        bounds: np.ndarray,
        grid: OccupancyGrid | None,
        device: torch.device,
        seed: int,
    ):
        self.config = config
        self.num_classes = int(num_classes)
        self.near, self.far = float(near), float(far)
        self.bounds = torch.as_tensor(np.asarray(bounds, dtype=np.float32))  # [2, 3] world box (CPU)
        self.grid = grid.to(device) if grid is not None else None
        self.seed = int(seed)
        self.step = 0
        self._device = torch.device(device)
        # Weights from a private, seeded RNG on the CPU: the same seed gives the same field anywhere.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.coarse = self.build_network().to(self._device)
            self.fine = self.build_network().to(self._device) if config.n_fine > 0 else None
        self._gen = torch.Generator(device=self._device)
        self._gen.manual_seed(self.seed)
        self._optimizer: torch.optim.Optimizer | None = None
        self._compiled: dict[int, object] = {}
        self._bf16 = _use_bf16(config.mixed_precision, self._device)

    # ----- what an adapter provides -------------------------------------------------------------
    @abstractmethod
    def build_network(self) -> nn.Module:
        """A new point network (see the module docstring for its forward contract)."""

    def make_optimizer(self, params: list[nn.Parameter]) -> torch.optim.Optimizer:
        """Adam at config.lr (Semantic-NeRF: betas 0.9/0.999, eps 1e-8, torch's defaults); the fused
        kernel where this torch has it for the device (one kernel instead of ~10 per tensor)."""
        try:
            return torch.optim.Adam(params, lr=self.config.lr, fused=True)
        except (RuntimeError, TypeError, ValueError):
            return torch.optim.Adam(params, lr=self.config.lr)

    # ----- construction ------------------------------------------------------------------------
    @classmethod
    def preset_config(cls, preset: str) -> VolumetricConfig:
        if preset not in cls.preset_configs:
            raise InputError(f"unknown preset '{preset}' for model '{cls.name}': choose one of {', '.join(cls.preset_configs)}")
        return cls.preset_configs[preset]

    @classmethod
    def create(
        cls, scene: Scene, preset: str, device: torch.device, seed: int, config: VolumetricConfig | None = None
    ) -> "VolumetricField":
        cfg = config if config is not None else cls.preset_config(preset)
        points = scene_points(scene, scene.train_ids)
        grid = None
        if cfg.depth_guided and points is not None:
            grid = OccupancyGrid.from_points(points, cfg.grid_resolution, cfg.grid_dilation)
        elif cfg.depth_guided:
            warnings.warn(
                f"scene '{scene.name}' has no sensor depth: depth-guided sampling falls back to "
                f"{cfg.n_coarse} stratified samples over near..far, expect a poor field",
                stacklevel=2,
            )
        bounds = scene_bounds(scene, scene.train_ids, points)
        return cls(cfg, scene.num_classes, scene.near, scene.far, bounds, grid, torch.device(device), seed)

    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def networks(self) -> dict[str, nn.Module]:
        return {"coarse": self.coarse} | ({"fine": self.fine} if self.fine is not None else {})

    @property
    def samples_per_ray(self) -> int:
        """Point-network evaluations per ray: coarse, plus coarse + fine for the fine network (NeRF)."""
        c, f = self.config.n_coarse, self.config.n_fine
        return c + (c + f if f > 0 else 0)

    def forward_flops_per_ray(self) -> float:
        """Forward MLP FLOPs of one ray through every pass (bench_fields' FLOP rate)."""

        def per(net, n):
            s = net.flops_per_sample() if hasattr(net, "flops_per_sample") else linear_flops(net)
            r = net.flops_per_ray() if hasattr(net, "flops_per_ray") else 0
            return n * s + r

        c, f = self.config.n_coarse, self.config.n_fine
        return per(self.coarse, c) + (per(self.fine, c + f) if self.fine is not None else 0)

    # ----- rendering ---------------------------------------------------------------------------
    def _net(self, net: nn.Module):
        """The network's forward, compiled when config.compile asks and compilation works."""
        if not self.config.compile:
            return net
        key = id(net)
        if key not in self._compiled:
            try:
                self._compiled[key] = torch.compile(net, dynamic=True)
            except Exception:  # noqa: BLE001 - no compiler on this machine: eager it is
                self._compiled[key] = net
        return self._compiled[key]

    def _eval(self, net, t, origins, dirs, viewdirs, norms, train):
        pts = origins[:, None, :] + t[..., None] * dirs[:, None, :]
        fn = self._net(net)
        with torch.autocast(self._device.type, dtype=torch.bfloat16, enabled=self._bf16):
            try:
                raw, rgb, logits = fn(pts, viewdirs)
            except Exception:
                if fn is net:
                    raise
                self._compiled[id(net)] = net  # compiled graph failed at run time: fall back silently
                raw, rgb, logits = net(pts, viewdirs)
        raw, rgb, logits = raw.float(), rgb.float(), logits.float()
        if train and self.config.sigma_noise_std > 0:
            raw = raw + torch.randn(raw.shape, generator=self._gen, device=raw.device) * self.config.sigma_noise_std
        w = alpha_weights(activate_density(raw, self.config.density_activation), t, norms)
        return {"t": t, "weights": w, "rgb": composite(w, rgb), "logits": composite(w, logits), "depth": render_depth(w, t)}

    def _passes(self, origins: torch.Tensor, dirs: torch.Tensor, train: bool, band=None) -> list[dict]:
        """Coarse pass and, with n_fine > 0, the fine pass over coarse + importance samples (NeRF).
        band: precomputed (t0, t1) [R, runs] of the occupancy grid for these rays (training pixels)."""
        cfg = self.config
        norms = dirs.norm(dim=-1)
        viewdirs = dirs / norms[:, None]
        if self.grid is not None:
            t0, t1 = band if band is not None else self.grid.bands(origins, dirs, self.near, self.far, cfg.grid_runs)[:2]
            t = stratified_in_intervals(t0, t1, cfg.n_coarse, perturb=train, generator=self._gen)
        else:
            t0 = torch.full_like(norms, self.near)
            t1 = torch.full_like(norms, self.far)
            t = stratified_samples(t0, t1, cfg.n_coarse, perturb=train, generator=self._gen)
        out = [self._eval(self.coarse, t, origins, dirs, viewdirs, norms, train)]
        if self.fine is not None:
            w = out[0]["weights"].detach()
            mids = 0.5 * (t[:, 1:] + t[:, :-1])
            t_f = sample_pdf(mids, w[:, 1:-1], cfg.n_fine, deterministic=not train, generator=self._gen)
            t_all, _ = torch.sort(torch.cat([t, t_f.detach()], -1), -1)
            out.append(self._eval(self.fine, t_all, origins, dirs, viewdirs, norms, train))
        return out

    def render_rays(self, origins: torch.Tensor, directions: torch.Tensor) -> RenderOutput:
        parts: dict[str, list[torch.Tensor]] = {"rgb": [], "logits": [], "depth": []}
        chunk = max(1, self.config.chunk_samples // self.samples_per_ray)
        with torch.inference_mode():
            for i in range(0, len(origins), chunk):
                o = origins[i : i + chunk].to(self._device, torch.float32)
                d = directions[i : i + chunk].to(self._device, torch.float32)
                last = self._passes(o, d, train=False)[-1]
                for k in parts:
                    parts[k].append(last[k])
        if not parts["depth"]:
            z = torch.zeros(0, device=self._device)
            return RenderOutput(logits=z.reshape(0, self.num_classes), depth=z, rgb=z.reshape(0, 3))
        cat = {k: torch.cat(v) for k, v in parts.items()}
        return RenderOutput(logits=cat["logits"], depth=cat["depth"], rgb=cat["rgb"])

    # ----- training ----------------------------------------------------------------------------
    def _loss(self, passes: list[dict], batch: _Batch, rows: slice, counts: tuple) -> torch.Tensor:
        """The step's loss restricted to batch rays `rows`, normalised by whole-batch counts
        (rays, labelled rays, rays with depth), so that chunk losses add up to the batch loss."""
        cfg = self.config
        n_rays, n_lab, n_depth = counts
        lab = batch.labels[rows]
        loss = torch.zeros((), device=self._device)
        for p in passes:
            loss = loss + F.mse_loss(p["rgb"], batch.rgb[rows], reduction="sum") / (3 * n_rays)
            if cfg.semantic_weight > 0:
                ce = F.cross_entropy(p["logits"], lab, ignore_index=-1, reduction="sum") / n_lab
                loss = loss + cfg.semantic_weight * ce
            if cfg.depth_weight > 0 and batch.depth is not None:
                d = batch.depth[rows]
                err = (p["depth"] - d).abs() * (d > 0)
                loss = loss + cfg.depth_weight * err.sum() / n_depth
        return loss

    @property
    def train_chunk_samples(self) -> int:
        """Point-network evaluations per training chunk; 0 = the whole batch. Auto on the CPU: 2^14,
        measured fastest for the paper preset (its GEMMs then stay in cache; 2^16 is 1.5x slower)."""
        return self.config.train_chunk_samples or (1 << 14 if self._device.type == "cpu" else 0)

    def _step(self, batch: _Batch) -> torch.Tensor:
        """Forward and backward of one batch in ray chunks (config.train_chunk_samples) whose
        gradients accumulate: the same loss and gradient as the whole batch at once, in less
        memory. Returns the (detached) batch loss."""
        n = len(batch.rgb)
        counts = (
            n,
            (batch.labels >= 0).sum().clamp(min=1),
            (batch.depth > 0).sum().clamp(min=1) if batch.depth is not None else 1,
        )
        per_chunk = self.train_chunk_samples
        chunk = max(1, per_chunk // self.samples_per_ray) if per_chunk else n
        total = torch.zeros((), device=self._device)
        for i in range(0, n, chunk):
            rows = slice(i, i + chunk)
            band = (batch.band[0][rows], batch.band[1][rows]) if batch.band is not None else None
            passes = self._passes(batch.origins[rows], batch.dirs[rows], train=True, band=band)
            loss = self._loss(passes, batch, rows, counts)
            loss.backward()
            total += loss.detach()
        return total

    def fit(self, scene: Scene, labels: np.ndarray, progress: bool = True) -> TrainStats:
        t_start = time.perf_counter()
        data = self.prepare_training(scene, labels)
        stats = self.train_steps(data, self.config.steps, progress)
        stats.seconds = time.perf_counter() - t_start
        return stats

    def prepare_training(self, scene: Scene, labels: np.ndarray) -> _TrainingData:
        """The training frames on the device (and their grid bands): fit's setup, split out so that
        bench_fields can time the steps alone."""
        return _TrainingData(scene, np.asarray(labels), self._device, self.grid, self.config.grid_runs)

    def lr_at(self, step: int) -> float:
        """Semantic-NeRF's schedule: lr * decay_rate ** (step / decay_steps)."""
        return self.config.lr * self.config.lr_decay_rate ** (step / self.config.lr_decay_steps)

    def train_steps(self, data: _TrainingData, steps: int, progress: bool = False) -> TrainStats:
        """`steps` optimisation steps; TrainStats.rays_per_s counts these steps only."""
        cfg = self.config
        if self._optimizer is None:
            self._optimizer = self.make_optimizer([p for n in self.networks.values() for p in n.parameters()])
        opt = self._optimizer
        for n in self.networks.values():
            n.train()
        t_start = time.perf_counter()
        loss_value = float("nan")
        bar = _progress(progress)
        task = bar.add_task(f"training {self.name}", total=steps, loss=float("nan"), rays=0.0) if bar else None
        try:
            for i in range(steps):
                lr = self.lr_at(self.step)
                for g in opt.param_groups:
                    g["lr"] = lr * g.get("lr_scale", 1.0)
                opt.zero_grad(set_to_none=True)
                loss = self._step(data.sample(cfg, self._gen))
                opt.step()
                self.step += 1
                if bar is not None and (i % 10 == 9 or i == steps - 1):
                    loss_value = float(loss)
                    bar.update(task, completed=i + 1, loss=loss_value, rays=(i + 1) * cfg.rays_per_step / (time.perf_counter() - t_start))
            if steps:
                loss_value = float(loss)
        finally:
            if bar is not None:
                bar.stop()
            for n in self.networks.values():
                n.eval()
        seconds = time.perf_counter() - t_start
        return TrainStats(
            steps=steps,
            seconds=seconds,
            rays_per_s=steps * cfg.rays_per_step / seconds if seconds > 0 else 0.0,
            samples_per_ray=float(self.samples_per_ray),
            final_loss=loss_value,
        )

    # ----- files -------------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        path = Path(path)
        state = {
            "format": CHECKPOINT_FORMAT,
            "adapter": self.name,
            "config": asdict(self.config),
            "num_classes": self.num_classes,
            "near": self.near,
            "far": self.far,
            "bounds": self.bounds,
            "grid": self.grid.state() if self.grid is not None else None,
            "networks": {k: v.state_dict() for k, v in self.networks.items()},
            "step": self.step,
            "seed": self.seed,
        }
        tmp = path.with_name(path.name + ".tmp")
        torch.save(state, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path, device: torch.device) -> "VolumetricField":
        path = Path(path)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, EOFError) as e:
            raise InputError(f"{path}: not a readable field checkpoint ({e})") from None
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or state.get("adapter") != cls.name:
            raise InputError(f"{path}: not a '{cls.name}' checkpoint")
        known = {f.name for f in fields(cls.config_class)}
        cfg = cls.config_class(**{k: v for k, v in state["config"].items() if k in known})
        grid = OccupancyGrid.from_state(state["grid"], "cpu") if state["grid"] is not None else None
        field = cls(cfg, state["num_classes"], state["near"], state["far"], state["bounds"].numpy(), grid, torch.device(device), state["seed"])
        for k, net in field.networks.items():
            net.load_state_dict(state["networks"][k])
            net.eval()
        field.step = int(state["step"])
        field._gen.manual_seed(field.seed + field.step)
        return field

    def export_onnx(self, path: Path) -> None:
        """Write the field as ONNX for the `onnx` adapter (adapters/onnx_field.py): the network that
        renders (fine if present) to `path` and, with a fine network, the coarse one beside it as
        `<stem>.coarse.onnx`. Each graph maps points [N,3], viewdirs [N,3] (unit) -> sigma [N]
        (activated, no noise), rgb [N,3], logits [N,C] with a dynamic N. Metadata (`semal_plugin.*`)
        carries the config, near/far, bounds and the occupancy grid, so the sampling is rebuilt
        exactly with semal_plugin.rendering."""
        path = Path(path)
        meta = {
            "adapter": self.name,
            "config": json.dumps(asdict(self.config)),
            "num_classes": str(self.num_classes),
            "near": repr(self.near),
            "far": repr(self.far),
            "bounds": json.dumps(self.bounds.tolist()),
        }
        if self.grid is not None:
            meta["grid"] = self.grid.to_json()
        targets = {"fine": path, "coarse": coarse_onnx_path(path)} if self.fine is not None else {"coarse": path}
        for role, dst in targets.items():
            self._export_network(self.networks[role], dst, meta | {"network": role})

    def _export_network(self, net: nn.Module, path: Path, meta: dict[str, str]) -> None:
        import onnx

        _register_bitwise_xor()
        wrapper = _PointExport(net, self.config.density_activation).eval()
        pts = torch.zeros(16, 3, device=self._device)
        dirs = torch.nn.functional.normalize(torch.ones(16, 3, device=self._device), dim=-1)
        tmp = path.with_name(path.name + ".tmp")
        # The TorchScript exporter on purpose: the dynamo one needs onnxscript and re-traces the
        # hash encoding's custom autograd gather; its deprecation notice is not the user's concern.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                wrapper,
                (pts, dirs),
                str(tmp),
                input_names=["points", "viewdirs"],
                output_names=["sigma", "rgb", "logits"],
                dynamic_axes={k: {0: "N"} for k in ("points", "viewdirs", "sigma", "rgb", "logits")},
                opset_version=18,  # BitwiseAnd/BitwiseXor (the hash encoding) need opset 18
                dynamo=False,
            )
        model = onnx.load(str(tmp))
        for k, v in meta.items():
            model.metadata_props.add(key=f"semal_plugin.{k}", value=v)
        onnx.save(model, str(tmp))
        tmp.replace(path)


def coarse_onnx_path(path: Path) -> Path:
    """Where export_onnx puts the coarse network of a field that also has a fine one."""
    path = Path(path)
    return path.with_name(path.stem + ".coarse.onnx")


@functools.cache
def _register_bitwise_xor() -> None:
    """The TorchScript exporter maps integer `&` to ONNX BitwiseAnd at opset 18 but has no mapping
    for `^`; the hash encoding's spatial hash needs it."""
    from torch.onnx import register_custom_op_symbolic

    def xor(g, a, b):
        return g.op("BitwiseXor", a, b)

    for op in ("aten::__xor_", "aten::bitwise_xor"):
        register_custom_op_symbolic(op, xor, 18)


class _PointExport(nn.Module):
    """Per-point view of a ray-structured point network, for ONNX export."""

    def __init__(self, net: nn.Module, activation: str):
        super().__init__()
        self.net, self.activation = net, activation

    def forward(self, points: torch.Tensor, viewdirs: torch.Tensor):
        raw, rgb, logits = self.net(points[:, None, :], viewdirs)
        return activate_density(raw[:, 0], self.activation), rgb[:, 0], logits[:, 0]


def _progress(enabled: bool):
    if not enabled:
        return None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("loss {task.fields[loss]:.4f}"),
        TextColumn("{task.fields[rays]:,.0f} rays/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    bar.start()
    return bar
