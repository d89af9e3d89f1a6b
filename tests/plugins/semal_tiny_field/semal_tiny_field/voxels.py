"""`voxel_grid`: a dense voxel grid of density, colour and class logits, volume-rendered: a plain
FieldModel written only against semal-plugin's extension API (docs/extending.md#the-fieldmodel-contract)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from semal_plugin import FieldConfig, FieldModel, InputError, RenderOutput, Scene, TrainStats, frame_rays


@dataclass(frozen=True)
class VoxelConfig(FieldConfig):
    resolution: int = 32
    """voxels along each axis of the scene box"""
    samples: int = 32
    """samples per ray inside the scene box"""
    steps: int = 300
    """Adam steps per fit"""
    rays_per_step: int = 1024
    """rays per step, drawn from every training pixel"""
    lr: float = 0.1
    """Adam's learning rate"""
    depth_weight: float = 0.1
    """weight of the L1 loss to the sensor depth (metres), where there is one"""


class VoxelGrid(FieldModel):
    name = "voxel_grid"  # = the entry-point name
    config_class = VoxelConfig
    presets = {  # `fast` is what `run` uses without --preset
        "tiny": VoxelConfig(samples=16, steps=60, rays_per_step=256, lr=0.2, image_width=80),
        "fast": VoxelConfig(resolution=64, steps=2000, image_width=160),
    }

    def __init__(self, config: VoxelConfig, num_classes: int, bounds: np.ndarray, near: float, far: float,
                 device: torch.device, seed: int):
        self.config, self.num_classes, self.near, self.far, self.seed = config, num_classes, near, far, seed
        self.bounds = torch.as_tensor(np.asarray(bounds, np.float32), device=device)
        g = torch.Generator().manual_seed(seed)  # weights from a seeded CPU generator: the same anywhere
        r = config.resolution
        self.grid = (0.1 * torch.randn(1, 4 + num_classes, r, r, r, generator=g)).to(device).requires_grad_()
        self.opt = torch.optim.Adam([self.grid], lr=config.lr)
        self.rng = torch.Generator().manual_seed(seed + 1)  # ray draws and jitter, saved with the field
        self.step = 0

    @classmethod
    def check_config(cls, config: VoxelConfig) -> None:
        super().check_config(config)
        for name in ("resolution", "samples", "steps", "rays_per_step"):
            if getattr(config, name) < 1:
                raise InputError(f"--model-config.{name.replace('_', '-')} must be >= 1, got {getattr(config, name)}")

    @classmethod
    def create(cls, scene: Scene, config: VoxelConfig, device: torch.device, seed: int) -> "VoxelGrid":
        lo, hi = scene.bounds()
        pad = 0.05 * (hi - lo)
        return cls(config, scene.num_classes, np.stack([lo - pad, hi + pad]), scene.near, scene.far, torch.device(device), seed)

    @property
    def device(self) -> torch.device:
        return self.grid.device

    def _render(self, o: torch.Tensor, d: torch.Tensor, jitter: bool) -> RenderOutput:
        lo, hi = self.bounds
        inv = 1.0 / torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)  # the ray's slab entry and exit
        ta, tb = (lo - o) * inv, (hi - o) * inv
        t0 = torch.minimum(ta, tb).amax(-1).clamp(min=self.near)
        t1 = torch.maximum(ta, tb).amin(-1).clamp(max=self.far)
        t1 = torch.maximum(t1, t0)
        s = self.config.samples
        u = (torch.arange(s, device=o.device) + 0.5) / s
        if jitter:
            u = u + (torch.rand(len(o), s, generator=self.rng).to(o.device) - 0.5) / s
        t = t0[:, None] + (t1 - t0)[:, None] * u  # [N, S] z-depths: directions have unit camera-z
        x = o[:, None] + t[..., None] * d[:, None]
        xyz = 2 * (x - lo) / (hi - lo) - 1  # in [-1, 1]^3 inside the box; the grid's axes are (z, y, x)
        v = F.grid_sample(self.grid, xyz.reshape(1, -1, 1, 1, 3), align_corners=True).reshape(-1, len(o), s)
        sigma = F.softplus(v[0] - 1.0)
        delta = torch.cat([t[:, 1:] - t[:, :-1], (t1 - t[:, -1])[:, None]], -1)
        alpha = 1 - torch.exp(-sigma * delta)
        trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1 - alpha[:, :-1] + 1e-10], -1), -1)
        w = alpha * trans  # [N, S]
        rgb = (w[..., None] * torch.sigmoid(v[1:4]).permute(1, 2, 0)).sum(1)
        logits = (w[..., None] * v[4:].permute(1, 2, 0)).sum(1)
        return RenderOutput(logits=logits, depth=(w * t).sum(1), rgb=rgb)

    def render_rays(self, origins: torch.Tensor, directions: torch.Tensor) -> RenderOutput:
        n, dev = len(origins), self.device
        if n == 0:  # an empty batch renders empty tensors of the right shapes
            return RenderOutput(torch.zeros(0, self.num_classes, device=dev), torch.zeros(0, device=dev), torch.zeros(0, 3, device=dev))
        with torch.no_grad():
            outs = [self._render(o, d, False) for o, d in zip(origins.split(8192), directions.split(8192))]
        return RenderOutput(*(torch.cat([getattr(o, k) for o in outs]) for k in ("logits", "depth", "rgb")))

    def fit(self, scene: Scene, labels: np.ndarray, progress: bool = True) -> TrainStats:
        t_start, ids, (w, h) = time.perf_counter(), scene.train_ids, scene.image_size
        rays = [frame_rays(scene.intrinsics[i], scene.poses[i], w, h) for i in ids]  # row-major, as the labels
        origins, dirs = (torch.from_numpy(np.concatenate(a)) for a in zip(*rays))
        rgb = torch.from_numpy(scene.images[ids].reshape(-1, 3)).float() / 255
        lab = torch.from_numpy(np.asarray(labels).reshape(-1)).long()
        depth = torch.from_numpy(scene.depths[ids].reshape(-1)) if scene.depths is not None else None
        loss = torch.zeros(())
        for _ in range(self.config.steps):
            pix = torch.randint(0, len(rgb), (self.config.rays_per_step,), generator=self.rng)
            out = self._render(origins[pix].to(self.device), dirs[pix].to(self.device), True)
            loss = F.mse_loss(out.rgb, rgb[pix].to(self.device))
            labelled = lab[pix] >= 0
            if labelled.any():
                loss = loss + F.cross_entropy(out.logits[labelled.to(self.device)], lab[pix][labelled].to(self.device))
            if depth is not None and self.config.depth_weight > 0:
                z = depth[pix].to(self.device)
                loss = loss + self.config.depth_weight * ((out.depth - z).abs() * (z > 0)).mean()
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
            self.step += 1
        seconds = time.perf_counter() - t_start
        n = self.config.steps * self.config.rays_per_step
        return TrainStats(self.config.steps, seconds, n / max(seconds, 1e-9), float(self.config.samples), float(loss.detach()))

    def save(self, path: Path) -> None:
        torch.save({
            "config": dataclasses.asdict(self.config), "num_classes": self.num_classes, "bounds": self.bounds.cpu(),
            "near": self.near, "far": self.far, "seed": self.seed, "step": self.step, "grid": self.grid.detach().cpu(),
            "optimizer": self.opt.state_dict(), "rng": self.rng.get_state(),  # an exact warm resume needs both
        }, path)

    @classmethod
    def load(cls, path: Path, device: torch.device) -> "VoxelGrid":
        s = torch.load(path, map_location="cpu", weights_only=True)
        field = cls(VoxelConfig(**s["config"]), s["num_classes"], s["bounds"].numpy(), s["near"], s["far"], torch.device(device), s["seed"])
        with torch.no_grad():
            field.grid.copy_(s["grid"])
        field.opt.load_state_dict(s["optimizer"])
        field.rng.set_state(s["rng"])
        field.step = s["step"]
        return field
