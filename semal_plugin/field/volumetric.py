"""`VolumetricField`: a trainable point network + NeRF volume rendering, the base of the built-in
adapters. An adapter of this kind writes only its network and its presets:

    @dataclass(frozen=True)
    class MyConfig(VolumetricConfig):          # network options; inherit sampling/training ones
        width: int = 64

    class MyField(VolumetricField):
        name = "my_field"
        config_class = MyConfig
        presets = {"tiny": MyConfig(steps=200, image_width=80), "fast": MyConfig(...)}

        def build_network(self) -> nn.Module:  # called once per network (coarse, and fine if any)
            return MyNet(self.config, self.num_classes, self.bounds)

`create(scene, config, device, seed)` takes a config instance: a preset (`MyField.preset("fast")`)
or any variation of it (`dataclasses.replace(MyField.preset("fast"), steps=10)`). The network
contract is `semal_plugin.field.renderer`'s; `self.bounds` ([2,3] world box) is known before
`build_network` runs. Optional hook: `make_optimizer(params)` (default: Adam at config.lr over one
flat tensor of the parameters, field/flat_adam.py; a torch optimiser's param group may carry
"lr_scale", which the lr schedule multiplies in).

The parts: rendering (field/renderer.py), training (field/trainer.py: seeded ray sampling,
schedule, progress; field/losses.py: what a step minimises), files (field/checkpoint.py:
checkpoints and ONNX export). The speed work that changes nothing beyond float32 rounding
(precision, denormals, split-K GEMMs, FlatAdam, the compiled step) is field/performance.py,
field/flat_adam.py and field/compiled.py.
"""

from __future__ import annotations

import warnings
from abc import abstractmethod
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..scene import Scene
from .base import TrainStats, check_bounds, fit_in_steps
from .checkpoint import config_from_dict, export_onnx, read_checkpoint, save_checkpoint
from .flat_adam import FlatAdam
from .occupancy import DensityGrid, OccupancyGrid
from .renderer import VolumetricConfig, VolumetricRenderer, activate_density
from .trainer import TrainingData, train_steps


class VolumetricField(VolumetricRenderer):
    """A VolumetricRenderer that trains (see the module docstring)."""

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
        self.bounds = torch.as_tensor(np.asarray(bounds, dtype=np.float32))  # build_network may read these
        # Weights from a private, seeded RNG on the CPU: the same seed gives the same field anywhere.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            coarse = self.build_network()
            fine = self.build_network() if config.n_fine > 0 else None
        super().__init__(config, num_classes, near, far, bounds, grid, device, coarse, fine, seed)
        self.step = 0
        self._optimizer: torch.optim.Optimizer | FlatAdam | None = None
        self._optimizer_state: dict | None = None  # a loaded checkpoint's, applied when the optimiser is made

    @abstractmethod
    def build_network(self) -> nn.Module:
        """A new point network (the contract is in semal_plugin.field.renderer)."""

    def make_optimizer(self, params: list[nn.Parameter]) -> torch.optim.Optimizer | FlatAdam:
        """Adam at config.lr (Semantic-NeRF: betas 0.9/0.999, eps 1e-8, torch's defaults): over one
        flat tensor of all the parameters where they are float32 on one device (FlatAdam, the same
        update to float32 rounding), else torch's."""
        if FlatAdam.supports(params):
            return FlatAdam(params, self.config.lr, flush_denormals=self.config.flush_denormal_grads)
        try:  # fused where this torch has the kernel for these parameters
            return torch.optim.Adam(params, lr=self.config.lr, fused=True)
        except (RuntimeError, TypeError, ValueError):
            return torch.optim.Adam(params, lr=self.config.lr)

    def optimizer(self) -> torch.optim.Optimizer | FlatAdam:
        if self._optimizer is None:
            self._optimizer = self.make_optimizer([p for n in self.networks.values() for p in n.parameters()])
            if self._optimizer_state is not None:
                self._optimizer.load_state_dict(self._optimizer_state)
                self._optimizer_state = None
        return self._optimizer

    def optimizer_state(self) -> dict | None:
        """What a checkpoint keeps of the optimiser (None before the first fit), so that a loaded
        field trains on exactly as this one would (the warm resume of docs/extending.md)."""
        return self._optimizer_state if self._optimizer is None else self._optimizer.state_dict()

    @classmethod
    def check_config(cls, config: VolumetricConfig) -> None:
        super().check_config(config)
        check_bounds(config, {  # option: (lowest allowed value, whether the lowest itself is allowed)
            "steps": (0, True), "rays_per_step": (1, True), "images_per_step": (0, True), "lr": (0, False),
            "lr_decay_rate": (0, False), "lr_decay_steps": (0, False), "semantic_weight": (0, True),
            "n_coarse": (1, True), "n_fine": (0, True), "sigma_noise_std": (0, True), "grid_resolution": (2, True),
            "grid_dilation": (0, True), "grid_runs": (1, True), "depth_weight": (0, True),
            "labelled_ray_fraction": (0, True), "chunk_samples": (1, True), "train_chunk_samples": (0, True),
            "semantic_smoothness": (0, True), "smoothness_radius": (0, False), "smoothness_colour_tau": (0, False),
            "grid_warmup": (0, True), "grid_update_every": (1, True), "grid_update_share": (0, False), "grid_decay": (0, True),
            "grid_opacity": (0, False),
        }, {"labelled_ray_fraction": 1, "grid_resolution": 1024, "grid_update_share": 1, "grid_decay": 1, "grid_opacity": 0.999})

    @classmethod
    def create(cls, scene: Scene, config: VolumetricConfig, device: torch.device, seed: int) -> "VolumetricField":
        points = scene.points(scene.train_ids)
        bounds = scene.bounds(scene.train_ids, points)
        grid = None
        source = config.grid_source
        if source == "auto":
            source = "depth" if points is not None else "learned"
        if config.depth_guided and source == "learned":
            # Instant-NGP's density grid over the field's box (without depth: the view frusta cut
            # at far), empty until its first update (docs/departures.md#learned-occupancy).
            ids = scene.train_ids
            cameras = (scene.intrinsics[ids], scene.poses[ids], scene.image_size)
            grid = DensityGrid.over_box(bounds, config.grid_resolution, cameras, scene.near, scene.far, config.grid_opacity,
                                        config.grid_dilation)
        elif config.depth_guided and points is not None:
            grid = OccupancyGrid.from_points(points, config.grid_resolution, config.grid_dilation)
        elif config.depth_guided:
            warnings.warn(
                f"scene '{scene.name}' has no sensor depth: depth-guided sampling (--model-config.grid-source depth) falls "
                f"back to {config.n_coarse} stratified samples over near..far, expect a poor field",
                stacklevel=2,
            )
        return cls(config, scene.num_classes, scene.near, scene.far, bounds, grid, torch.device(device), seed)

    # ----- the learned grid (docs/departures.md#learned-occupancy) -------------------------------
    @property
    def learned_grid(self) -> DensityGrid | None:
        return self.grid if isinstance(self.grid, DensityGrid) else None

    def grid_due(self) -> bool:
        """Whether the learned grid updates before the step `self.step`: at grid_warmup, then every
        grid_update_every steps."""
        cfg = self.config
        s = self.step - cfg.grid_warmup
        return self.learned_grid is not None and s >= 0 and s % cfg.grid_update_every == 0

    def grid_density(self, points: torch.Tensor) -> torch.Tensor:
        """The field's density (activated, no noise) at world points [M, 3]: of the fine network
        where there is one (it renders), else the coarse; in chunks of chunk_samples."""
        net = self.fine if self.fine is not None else self.coarse
        view = torch.tensor([[0.0, 0.0, 1.0]], device=self._device)
        out = []
        with torch.inference_mode():
            for i in range(0, len(points), self.config.chunk_samples):
                raw, _, _ = self.evaluate_points(net, points[None, i : i + self.config.chunk_samples], view)
                out.append(activate_density(raw[0], self.config.density_activation))
        return torch.cat(out) if out else torch.zeros(0, device=self._device)

    def update_grid(self) -> None:
        """One update of the learned grid from the field's density (DensityGrid.update)."""
        grid = self.learned_grid
        cells = grid.choose_cells(self.config.grid_update_share, self._gen)
        grid.update(self.grid_density, cells, self.config.grid_decay, self._gen)

    # ----- training ----------------------------------------------------------------------------
    @property
    def train_chunk_samples(self) -> int:
        """Point-network evaluations per training chunk; 0 = the whole batch. Auto on the CPU: 2^14,
        measured fastest for the paper preset (docs/performance.md#where-a-training-step-goes)."""
        return self.config.train_chunk_samples or (1 << 14 if self._device.type == "cpu" else 0)

    def lr_at(self, step: int) -> float:
        """Semantic-NeRF's schedule: lr * decay_rate ** (step / decay_steps)."""
        return self.config.lr * self.config.lr_decay_rate ** (step / self.config.lr_decay_steps)

    def prepare_training(self, scene: Scene, labels: np.ndarray) -> TrainingData:
        """The training frames on the device (and their grid bands): fit's setup, split out so that
        `bench train` can time the steps alone."""
        cfg = self.config
        # A learned grid changes every grid_update_every steps: the rays drawn between two updates
        # decide whether its per-pixel table pays (TrainingData).
        rays = (cfg.grid_update_every if self.learned_grid is not None else cfg.steps) * cfg.rays_per_step
        return TrainingData(scene, np.asarray(labels), self._device, self.grid, self.config.grid_runs, rays)

    def train_steps(self, data: TrainingData, steps: int, progress: bool = False) -> TrainStats:
        return train_steps(self, data, steps, progress)

    def fit(self, scene: Scene, labels: np.ndarray, progress: bool = True) -> TrainStats:
        return fit_in_steps(self, scene, labels, self.config.steps, progress)

    # ----- files -------------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        save_checkpoint(self, path)

    @classmethod
    def load(cls, path: Path, device: torch.device) -> "VolumetricField":
        state = read_checkpoint(path, cls.name)
        cfg = config_from_dict(cls.config_class, state["config"])
        grid = OccupancyGrid.from_state(state["grid"], "cpu") if state["grid"] is not None else None
        field = cls(cfg, state["num_classes"], state["near"], state["far"], state["bounds"].numpy(), grid, torch.device(device), state["seed"])
        for k, net in field.networks.items():
            net.load_state_dict(state["networks"][k])
            net.eval()
        field.step = int(state["step"])
        if state.get("generator") is not None and state.get("generator_device") == field.device.type:
            field._gen.set_state(state["generator"])
        else:  # an older checkpoint, or one from another kind of device: reseeded
            field._gen.manual_seed(field.seed + field.step)
        field._optimizer_state = state.get("optimizer")
        return field

    def export_onnx(self, path: Path) -> None:
        """Write the field as ONNX for the `onnx` adapter (semal_plugin.field.checkpoint)."""
        export_onnx(self, path)
