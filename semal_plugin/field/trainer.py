"""Training of a `VolumetricField`: the training frames on the device, the ray sampler over them,
and the optimisation loop with its learning-rate schedule and progress bar. What a step minimises
is field/losses.py; how a step runs (eager, compiled chunks, one compiled graph) is
`step_function`, whose compiled paths are field/compiled.py.

Faithful Semantic-NeRF behaviour is what the config defaults give (one random image per step,
MSE on colour of every pass + 0.04 x cross-entropy on labelled rays, lr decayed by
0.1^(step/250000); paper Sec. IV-B); the CPU departures are named VolumetricConfig options
(docs/departures.md#cpu-presets).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch

from ..geometry.rays import pixel_rays_torch
from ..scene import Scene
from .base import TrainStats
from .compiled import FieldLoss, chunk_backward, whole_step, whole_steps
from .losses import batch_counts
from .occupancy import OccupancyGrid
from .renderer import VolumetricConfig

if TYPE_CHECKING:
    from .volumetric import VolumetricField


# The per-pixel ray table of depth-guided training (TrainingData) is built up to this size.
TABLE_MAX_BYTES = 1 << 30


class Batch:
    """One step's rays and targets (all tensors on the field's device)."""

    __slots__ = ("origins", "dirs", "rgb", "labels", "depth", "band")

    def __init__(self, origins, dirs, rgb, labels, depth, band):
        self.origins, self.dirs, self.rgb, self.labels, self.depth = origins, dirs, rgb, labels, depth
        self.band = band  # (t0, t1) per ray from the occupancy grid, or None


class TrainingData:
    """The training frames on the device, and the ray samplers over them."""

    AHEAD = 32  # steps whose pixels are drawn, and rays gathered or marched, together (sample)

    def __init__(
        self, scene: Scene, labels: np.ndarray, device: torch.device, grid: OccupancyGrid | None, runs: int, rays_to_draw: int
    ):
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
        # Depth-guided sampling needs each ray's grid band (a march through the occupancy grid).
        # Where a fit draws at least as many rays as the frames have pixels (the built-in room:
        # 1.5M rays, 0.6M pixels), every pixel's ray, band, colour and depth go into one table
        # once, so that a step draws its rays with one gather instead of tens of small kernels.
        # Larger scenes (the paper's 180 frames at 320x240: 13.8M pixels) march only the rays they
        # draw, AHEAD steps at a time: marching every pixel would cost more than the fit.
        self.grid, self.near, self.far, self.runs = grid, scene.near, scene.far, runs
        self.table = None
        self._ahead: list[Batch] = []  # drawn steps not handed out yet
        n_pixels = n * h * w
        # A learned grid (DensityGrid) changes at each update, and the bands with it (regrid): there
        # `rays_to_draw` is the rays drawn between two updates, so the table is rebuilt only where
        # that costs less than marching the rays drawn (docs/performance.md#without-sensor-depth).
        if grid is not None and n_pixels <= rays_to_draw and n_pixels * (10 + 2 * runs) * 4 <= TABLE_MAX_BYTES:
            all_px = torch.arange(n_pixels, device=device)
            rows = []
            for i in range(0, n_pixels, 1 << 16):
                px = all_px[i : i + (1 << 16)]
                o, d = self.rays(px)
                a, b, _ = grid.bands(o, d, scene.near, scene.far, runs)
                rows.append(torch.cat([o, d, a, b] + self._targets(px), 1))
            self.table = torch.cat(rows)

    def regrid(self, grid: OccupancyGrid) -> None:
        """Use `grid` from now on (a learned grid after its update): the table's bands, and those of
        the steps drawn ahead, become those of a fresh march through it."""
        self.grid = grid
        k = self.runs
        if self.table is not None:
            for i in range(0, len(self.table), 1 << 16):
                rows = self.table[i : i + (1 << 16)]
                a, b, _ = grid.bands(rows[:, :3], rows[:, 3:6], self.near, self.far, k)
                rows[:, 6 : 6 + 2 * k] = torch.cat([a, b], 1)
        if self._ahead:
            o = torch.cat([b.origins for b in self._ahead])
            d = torch.cat([b.dirs for b in self._ahead])
            t0, t1, _ = grid.bands(o, d, self.near, self.far, k)
            for b, a0, a1 in zip(self._ahead, t0.split([len(b.origins) for b in self._ahead]),
                                 t1.split([len(b.origins) for b in self._ahead])):
                b.band = (a0, a1)

    def _targets(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """Colour in [0, 1] and (when the scene has it) sensor depth of flat pixels, [N, 3] + [N, 1]."""
        out = [self.images[flat].to(torch.float32) / 255.0]
        if self.depths is not None:
            out.append(self.depths[flat][:, None])
        return out

    def rays(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rays through flat pixel indices (frame * H * W + v * W + u)."""
        f = flat // (self.h * self.w)
        pix = flat % (self.h * self.w)
        return pixel_rays_torch(self.K[f], self.c2w[f], pix % self.w, pix // self.w)

    def pixels(self, cfg: VolumetricConfig, gen: torch.Generator, steps: int) -> torch.Tensor:
        """`steps` steps' flat pixel indices [steps, rays_per_step]: in each, rays from any pixel
        (from images_per_step random frames where set), then rays from labelled ones (uniform over
        their classes where class_balanced). Each kind is drawn for all the steps at once."""
        dev = self.labels.device
        r = cfg.rays_per_step
        n_lab = int(round(cfg.labelled_ray_fraction * r)) if len(self.labelled) else 0
        n_any = r - n_lab
        hw = self.h * self.w
        if cfg.images_per_step > 0:
            k = min(cfg.images_per_step, n_any) if n_any else 0
            frames = torch.randint(self.n, (steps, k), generator=gen, device=dev)
            frames = frames.repeat_interleave(-(-n_any // max(k, 1)), dim=1)[:, :n_any]
            flat = frames * hw + torch.randint(hw, (steps, n_any), generator=gen, device=dev)
        else:
            flat = torch.randint(self.n * hw, (steps, n_any), generator=gen, device=dev)
        if n_lab:
            if cfg.class_balanced:
                c = torch.randint(len(self.class_counts), (steps, n_lab), generator=gen, device=dev)
                u = torch.rand((steps, n_lab), generator=gen, device=dev)
                pos = self.class_starts[c] + (u * self.class_counts[c]).long().clamp(max=self.class_counts[c] - 1)
            else:
                pos = torch.randint(len(self.labelled), (steps, n_lab), generator=gen, device=dev)
            flat = torch.cat([flat, self.labelled[pos]], 1)
        return flat

    def sample(self, cfg: VolumetricConfig, gen: torch.Generator) -> Batch:
        """The next step's batch. The pixels of AHEAD steps are drawn together, and their rays
        gathered from the table or marched through the grid together: each of these costs per
        call, not per ray (~0.5 ms of a ~8 ms fast-preset step when drawn step by step)."""
        if not self._ahead:
            self._ahead = self._draw_ahead(cfg, gen)[::-1]
        return self._ahead.pop()

    def _draw_ahead(self, cfg: VolumetricConfig, gen: torch.Generator) -> list[Batch]:
        flats = self.pixels(cfg, gen, self.AHEAD)
        flat = flats.reshape(-1)
        if self.table is not None:
            row = self.table[flat]  # one gather: ray, band, colour, depth of every step
            k = self.runs
            o, d, t0, t1, rgb, depth = row.split([3, 3, k, k, 3, 1 if self.depths is not None else 0], 1)
            band, depth = (t0, t1), (depth[:, 0] if self.depths is not None else None)
        else:
            o, d = self.rays(flat)
            band = self.grid.bands(o, d, self.near, self.far, self.runs)[:2] if self.grid is not None else None
            rgb = self.images[flat].to(torch.float32) / 255.0
            depth = self.depths[flat] if self.depths is not None else None

        def per_step(x):
            return x.view(self.AHEAD, -1, *x.shape[1:]).unbind(0) if x is not None else [None] * self.AHEAD

        bands = zip(per_step(band[0]), per_step(band[1])) if band is not None else [None] * self.AHEAD
        labels = self.labels[flats].unbind(0)
        return [Batch(*step) for step in zip(per_step(o), per_step(d), per_step(rgb), labels, per_step(depth), bands)]


def train_step(field: "VolumetricField", batch: Batch) -> torch.Tensor:
    """Forward and backward of one batch in ray chunks (field.train_chunk_samples) whose gradients
    accumulate in the parameters' .grad: the same loss and gradient as the whole batch at once, in
    less memory. Each chunk compiled where `compiles(field)` (compiled.chunk_backward). Returns the
    (detached) batch loss; the optimiser's step is the caller's."""
    n = len(batch.rgb)
    counts = batch_counts(batch.labels, batch.depth)
    per_chunk = field.train_chunk_samples
    chunk = max(1, per_chunk // field.samples_per_ray) if per_chunk else n
    total = torch.zeros((), device=field.device)
    for i in range(0, n, chunk):
        rows = slice(i, i + chunk)
        band = (batch.band[0][rows], batch.band[1][rows]) if batch.band is not None else None
        depth = batch.depth[rows] if batch.depth is not None else None
        rgb = batch.rgb[rows]
        args = (batch.origins[rows], batch.dirs[rows], band, field.train_draws(len(rgb)), rgb, batch.labels[rows], depth, counts)
        total += chunk_backward(field, args).detach()
    return total


def step_function(field: "VolumetricField", opt) -> Callable[[Batch], torch.Tensor]:
    """How each optimisation step of a `train_steps` call runs: a function of the step's batch that
    computes the loss and gradient, updates the weights, and returns the (detached) loss. Chosen
    once per call, from the config and this process's compile state; all three paths give the same
    loss, gradient and update to float32 rounding (tests/field/test_compiled_step.py):

    - one graph (compiled.whole_step): forward, backward and FlatAdam's update traced as one
      compiled graph. Runs when `compiled.whole_steps(field, opt)`: config.compile, no compile has
      failed in this process, the optimiser is a FlatAdam, a step's rays fit one training chunk,
      and this torch traces torch.autograd.grad (the semantic_nerf `fast` preset). If compiling
      fails, the same graph runs eager for the rest of the call.
    - compiled chunks (train_step, each chunk through compiled.chunk_backward), then the
      optimiser's eager `step()`. Runs when config.compile and no compile has failed, but one of
      the other conditions does not hold (a torch optimiser, a batch of several chunks, or a
      torch that cannot trace autograd.grad).
    - eager (the same train_step and `step()`, each chunk eager): config.compile off (the `tiny`
      and `paper` presets), or compiling failed earlier in this process.
    """
    if whole_steps(field, opt):
        module = FieldLoss(field, opt)

        def one_graph(batch: Batch) -> torch.Tensor:
            return whole_step(field, module, opt, batch)

        return one_graph

    def chunked(batch: Batch) -> torch.Tensor:
        loss = train_step(field, batch)
        opt.step()
        return loss

    return chunked


def train_steps(field: "VolumetricField", data: TrainingData, steps: int, progress: bool = False) -> TrainStats:
    """`steps` optimisation steps of `field`; TrainStats.rays_per_s counts these steps only."""
    cfg = field.config
    opt = field.optimizer()
    step = step_function(field, opt)
    for n in field.networks.values():
        n.train()
    t_start = time.perf_counter()
    loss_value = float("nan")
    bar = _progress(progress)
    task = bar.add_task(f"training {field.name}", total=steps, loss=float("nan"), rays=0.0) if bar else None
    try:
        for i in range(steps):
            lr = field.lr_at(field.step)
            for g in opt.param_groups:
                g["lr"] = lr * g.get("lr_scale", 1.0)
            if field.grid_due():  # the learned grid's update, and the bands through it (regrid)
                field.update_grid()
                data.regrid(field.grid)
            opt.zero_grad(set_to_none=True)
            loss = step(data.sample(cfg, field._gen))
            field.step += 1
            if bar is not None and (i % 10 == 9 or i == steps - 1):
                loss_value = float(loss)
                bar.update(task, completed=i + 1, loss=loss_value, rays=(i + 1) * cfg.rays_per_step / (time.perf_counter() - t_start))
        if steps:
            loss_value = float(loss)
    finally:
        if bar is not None:
            bar.stop()
        for n in field.networks.values():
            n.eval()
    seconds = time.perf_counter() - t_start
    return TrainStats(
        steps=steps,
        seconds=seconds,
        rays_per_s=steps * cfg.rays_per_step / seconds if seconds > 0 else 0.0,
        samples_per_ray=float(field.samples_per_ray),
        final_loss=loss_value,
    )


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
