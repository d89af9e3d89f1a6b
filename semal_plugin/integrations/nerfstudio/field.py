"""Adapter `nerfstudio`: nerfstudio's semantic model, semantic-nerfw, trained and scored in our loop.

Needs the [nerfstudio] extra (docs/nerfstudio.md#nerfstudios-field-in-our-loop); nerfstudio is
imported only when a field is made or loaded, so everything else works without it.

A new field (`create`) is nerfstudio's semantic-nerfw built from its model config: a nerfacto
hash-grid field with a semantic head, two proposal networks, scene contraction; the proposal
networks are sized by the config (.model.SizedSemanticNerfWModel; `paper` keeps semantic-nerfw's
sizes). `fit` runs nerfstudio's own forward, losses and training callbacks on rays of our scene
(the training frames and ray helper of semal_plugin.field.trainer.TrainingData): colour on every
training pixel, nerfstudio's cross-entropy only on labelled ones (our -1 becomes its ignore index
-100, and a batch without a labelled ray leaves the term out instead of giving NaN). `paper` is
nerfstudio's semantic-nerfw as `ns-train semantic-nerfw` trains it (4096 rays, 30k steps, Adam 1e-2,
eps 1e-15, no schedule: a GPU run); `fast` and `tiny` are smaller grids and fewer samples for the CPU,
with half of each batch drawn from labelled pixels as our CPU presets do.

A field trained elsewhere (docs/nerfstudio.md#a-field-trained-with-ns-train):
`--model-config.nerfstudio-config outputs/.../config.yml` starts from an
`ns-train` output of a semantic model (its classes must be the scene's); with
`--model-config.steps 0` the loop scores that field as it is. The output is read like nerfstudio's
`eval_setup` (its config, its dataparser on its data, its latest checkpoint), with the checkpoint
unpickled under `weights_only` plus exactly the numpy types a scheduler's state holds.

Conventions (.frame): world points map into the model's frame with its
dataparser transform and scale, p_ns = s (R p + t); nerfstudio's rays have unit directions, so the
rendered depth (the expected depth, sum_i w_i t_i; semantic-nerfw's default is the median) is a
distance in its frame, and our camera-z depth is that distance / (s |d|) for our direction d.

LPIPS is left out of the models this adapter builds (.loading, `without_lpips`).
"""

from __future__ import annotations

import dataclasses
import io
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ...atomic import atomic_write_bytes
from ...errors import InputError
from ...field import FieldConfig, FieldModel, RenderOutput, TrainStats
from ...field.base import check_bounds, fit_in_steps
from ...field.checkpoint import config_from_dict
from ...field.trainer import TrainingData, _progress
from ...scene import Scene
from .frame import nerfstudio_frame
from .loading import ConfigLoader, build_model, check_trained_on_run, load_output, model_sizes, ns_model_config, read_trainer_config, require_nerfstudio

FORMAT = "semal_plugin.nerfstudio/1"
IGNORE = -100  # torch's CrossEntropyLoss ignore_index, which nerfstudio's semantic loss keeps


@dataclass(frozen=True)
class NerfstudioConfig(FieldConfig):
    """semantic-nerfw's options that matter here (nerfstudio's names; nerfstudio's defaults)."""

    nerfstudio_config: str = ""
    """an ns-train output (config.yml) of a semantic model to start from; "" = a new field"""
    steps: int = 30_000
    """optimisation steps a round (semantic-nerfw: 30k)"""
    rays_per_step: int = 4096
    """rays a step (semantic-nerfw: 4096)"""
    lr: float = 1e-2
    """Adam (eps 1e-15) of the field and the proposal networks, constant as in semantic-nerfw"""
    labelled_ray_fraction: float = 0.0
    """share of every batch drawn from labelled pixels (semantic-nerfw: 0, uniform; the CPU presets: 0.5)"""
    semantic_loss_weight: float = 1.0
    """weight of the cross-entropy on labelled rays against the colour loss (semantic-nerfw: 1)"""
    num_levels: int = 16
    """levels of the field's hash grid (semantic-nerfw: 16)"""
    max_res: int = 2048
    """finest resolution of the field's hash grid (semantic-nerfw: 2048)"""
    log2_hashmap_size: int = 19
    """log2 of the entries a level of the field's hash grid holds (semantic-nerfw: 19)"""
    proposal_num_levels: int = 8
    """levels of each proposal network's hash grid (semantic-nerfw: HashMLPDensityField's 8)"""
    proposal_max_res: tuple[int, ...] = (1024, 1024)
    """finest resolution of each proposal network's hash grid, one per network (semantic-nerfw: 1024, 1024)"""
    proposal_log2_hashmap_size: int = 18
    """log2 of the entries a level of a proposal network's hash grid holds (semantic-nerfw: 18)"""
    proposal_hidden_dim: int = 64
    """width of each proposal network's MLP (semantic-nerfw: 64)"""
    num_proposal_samples_per_ray: tuple[int, ...] = (256, 96)
    """samples a ray for each proposal network, in order (semantic-nerfw: 256, 96)"""
    num_nerf_samples_per_ray: int = 48
    """samples a ray for the field itself (semantic-nerfw: 48)"""
    render_chunk_rays: int = 1 << 16
    """rays per forward pass when rendering (it sets semantic-nerfw's eval_num_rays_per_chunk)"""


class NerfstudioField(FieldModel):
    name = "nerfstudio"
    config_class = NerfstudioConfig
    field_source_option = "nerfstudio_config"
    """the option naming a field trained elsewhere: `run --resume RUN --model-config.nerfstudio-config`
    scores that field in the run's next round (docs/nerfstudio.md#a-users-field-chooses-the-next-round)"""
    # The CPU presets depart from nerfstudio's defaults only in size (module docstring).
    _CPU = dict(labelled_ray_fraction=0.5, render_chunk_rays=8192, proposal_num_levels=5, proposal_hidden_dim=16)
    presets = {
        "tiny": NerfstudioConfig(
            **_CPU, steps=200, rays_per_step=512, num_levels=6, max_res=128, log2_hashmap_size=14,
            proposal_max_res=(64, 128), proposal_log2_hashmap_size=12,
            num_proposal_samples_per_ray=(16, 8), num_nerf_samples_per_ray=8, image_width=80,
        ),
        "fast": NerfstudioConfig(
            **_CPU, steps=1000, rays_per_step=512, num_levels=8, max_res=512, log2_hashmap_size=17,
            proposal_max_res=(128, 256), proposal_log2_hashmap_size=15,
            num_proposal_samples_per_ray=(32, 16), num_nerf_samples_per_ray=16, image_width=160,
        ),
        "paper": NerfstudioConfig(),
    }

    def __init__(self, model, config: NerfstudioConfig, classes: list[str], keep: int, transform: np.ndarray,
                 scale: float, near: float, far: float, device: torch.device, seed: int, step: int = 0):
        from nerfstudio.model_components.renderers import DepthRenderer

        self.model = model.to(device).eval()
        self.model.renderer_depth = DepthRenderer(method="expected")  # module docstring: expected, not median
        self.config = config
        self.classes = list(classes)  # the model's classes; the first `keep` are the scene's
        self.num_classes = int(keep)
        self.transform = torch.as_tensor(np.asarray(transform), dtype=torch.float32, device=device)  # [3, 4]
        self.scale = float(scale)
        self.near, self.far = float(near), float(far)
        self._device = torch.device(device)
        self.seed, self.step = int(seed), int(step)
        self._optimizer: torch.optim.Optimizer | None = None
        self._optimizer_state: dict | None = None  # a loaded checkpoint's, applied when the optimiser is made
        self._callbacks: list | None = None

    @property
    def device(self) -> torch.device:
        return self._device

    @classmethod
    def check_config(cls, config: NerfstudioConfig) -> None:
        super().check_config(config)
        require_nerfstudio()
        check_bounds(config, {
            "steps": (0, True), "rays_per_step": (1, True), "num_levels": (1, True), "max_res": (1, True),
            "log2_hashmap_size": (1, True), "proposal_num_levels": (1, True), "proposal_log2_hashmap_size": (1, True),
            "proposal_hidden_dim": (1, True), "num_nerf_samples_per_ray": (1, True), "render_chunk_rays": (1, True),
            "lr": (0, False), "labelled_ray_fraction": (0, True),
        }, {"labelled_ray_fraction": 1})
        n = len(config.num_proposal_samples_per_ray)
        if not n or min(config.num_proposal_samples_per_ray) < 1:
            raise InputError("--model-config.num-proposal-samples-per-ray needs positive sample counts, one per proposal network")
        if len(config.proposal_max_res) != n or min(config.proposal_max_res) < 1:
            raise InputError(f"--model-config.proposal-max-res needs {n} positive resolutions, one per proposal network")
        if config.nerfstudio_config:
            read_trainer_config(Path(config.nerfstudio_config))

    @classmethod
    def resolved_config(cls, config: NerfstudioConfig) -> NerfstudioConfig:
        """With --model-config.nerfstudio-config: the config with the loaded model's sizes in
        place of the preset's (so config.json says what scored), read from its config.yml; a
        config.yml that does not read is left to `check_config`, which names its problem."""
        if not config.nerfstudio_config:
            return config
        try:
            require_nerfstudio()  # nerfstudio imported without its import-time warnings, before our one sentence
            trainer = read_trainer_config(Path(config.nerfstudio_config))
        except InputError:
            return config
        return dataclasses.replace(config, **model_sizes(trainer.pipeline.model))

    @classmethod
    def check_field_for_run(cls, config: NerfstudioConfig, run_dir: Path, round_index: int) -> None:
        """An ns-train output chooses a resumed run's next round only if it was trained on the
        pool of the run's round `round_index` (`semal-data --pool-from RUN`): a field that saw
        other labels would make the run's label count untrue."""
        check_trained_on_run(Path(config.nerfstudio_config), Path(run_dir), round_index)

    @classmethod
    def check_scene(cls, scene: Scene, config: NerfstudioConfig) -> None:
        """An ns-train output is loaded once here, so that its every problem (data, checkpoint,
        classes) is known before a run writes anything; `create` loads it again."""
        if config.nerfstudio_config:
            load_output(Path(config.nerfstudio_config), scene)

    @classmethod
    def create(cls, scene: Scene, config: NerfstudioConfig, device: torch.device, seed: int) -> "NerfstudioField":
        cls.check_config(config)
        if config.nerfstudio_config:
            out = load_output(Path(config.nerfstudio_config), scene)
            return cls(out.model, config, out.classes, out.keep, out.transform, out.scale, scene.near, scene.far, device, seed, out.step)
        transform, scale = nerfstudio_frame(scene)
        ns_config = ns_model_config(config)
        # Distances in the model's frame: near at the nearest z, far past the farthest image corner.
        w, h = scene.image_size
        K = scene.intrinsics[scene.train_ids]
        tan_x = np.maximum(K[:, 0, 2], w - K[:, 0, 2]) / K[:, 0, 0]
        tan_y = np.maximum(K[:, 1, 2], h - K[:, 1, 2]) / K[:, 1, 1]
        corner = np.sqrt(1 + tan_x**2 + tan_y**2).max()  # |d| of the farthest corner's unit-z direction
        ns_config = dataclasses.replace(ns_config, near_plane=scene.near * scale, far_plane=scene.far * scale * float(corner))
        model = build_model(ns_config, scene.class_names, len(scene.train_ids), seed)
        return cls(model, config, scene.class_names, scene.num_classes, transform, scale, scene.near, scene.far, device, seed)

    # ----- rays ----------------------------------------------------------------------------------
    def _bundle(self, origins: torch.Tensor, dirs: torch.Tensor, cameras: torch.Tensor):
        """Our world rays (unit camera-z directions) as a nerfstudio RayBundle in the model's frame."""
        from nerfstudio.cameras.rays import RayBundle

        R, t = self.transform[:, :3], self.transform[:, 3]
        norms = dirs.norm(dim=-1, keepdim=True)
        return RayBundle(
            origins=self.scale * (origins @ R.T + t),
            directions=(dirs / norms) @ R.T,
            pixel_area=torch.ones_like(norms),
            camera_indices=cameras[:, None],
        ), norms[:, 0]

    def render_rays(self, origins: torch.Tensor, directions: torch.Tensor) -> RenderOutput:
        self.model.eval()
        parts: dict[str, list[torch.Tensor]] = {"rgb": [], "logits": [], "depth": []}
        chunk = self.config.render_chunk_rays
        with torch.no_grad():
            for i in range(0, len(origins), chunk):
                o = origins[i : i + chunk].to(self._device, torch.float32)
                d = directions[i : i + chunk].to(self._device, torch.float32)
                bundle, norms = self._bundle(o, d, torch.zeros(len(o), dtype=torch.long, device=self._device))
                out = self.model(bundle)
                parts["rgb"].append(out["rgb"].clamp(0, 1))
                parts["logits"].append(out["semantics"][:, : self.num_classes])
                parts["depth"].append((out["depth"][:, 0] / (self.scale * norms)).clamp(0, self.far))
        if not parts["depth"]:
            z = torch.zeros(0, device=self._device)
            return RenderOutput(logits=z.reshape(0, self.num_classes), depth=z, rgb=z.reshape(0, 3))
        return RenderOutput(**{k: torch.cat(v).float() for k, v in parts.items()})

    # ----- training --------------------------------------------------------------------------------
    def optimizer(self) -> torch.optim.Optimizer:
        if self._optimizer is None:
            groups = self.model.get_param_groups()
            self._optimizer = torch.optim.Adam([{"params": p} for p in groups.values()], lr=self.config.lr, eps=1e-15)
            if self._optimizer_state is not None:
                self._optimizer.load_state_dict(self._optimizer_state)
                self._optimizer_state = None
        return self._optimizer

    def run_callbacks(self, step: int, location: str) -> None:
        """The model's training callbacks at `location` (semantic-nerfw: the proposal weights' annealing)."""
        from nerfstudio.engine.callbacks import TrainingCallbackAttributes, TrainingCallbackLocation

        if self._callbacks is None:
            self._callbacks = self.model.get_training_callbacks(TrainingCallbackAttributes(None, None, None, None))
        for cb in self._callbacks:
            cb.run_callback_at_location(step, TrainingCallbackLocation[location])

    @property
    def samples_per_ray(self) -> int:
        """Network evaluations per ray: every proposal network's samples, then the field's."""
        return sum(self.model.config.num_proposal_samples_per_ray) + self.model.config.num_nerf_samples_per_ray

    def prepare_training(self, scene: Scene, labels: np.ndarray) -> TrainingData:
        """The training frames on the device: fit's setup, split out so that `bench train` times the
        steps alone. No occupancy grid: nerfstudio's proposal networks place the samples."""
        return TrainingData(scene, np.asarray(labels), self._device, grid=None, runs=1, rays_to_draw=0)

    def fit(self, scene: Scene, labels: np.ndarray, progress: bool = True) -> TrainStats:
        return fit_in_steps(self, scene, labels, self.config.steps, progress)

    def train_steps(self, data: TrainingData, steps: int, progress: bool = False) -> TrainStats:
        """`steps` steps of nerfstudio's forward, losses and callbacks (module docstring). A step's
        rays are drawn one step at a time, uniformly over the training pixels and the labelled ones."""
        cfg, dev = self.config, self._device
        labelled = data.labelled.sort().values  # in pixel order (TrainingData groups them by class)
        hw = data.h * data.w
        opt = self.optimizer()
        gen = torch.Generator(device=dev)
        gen.manual_seed(self.seed * 1_000_003 + self.step)
        n_lab = int(round(cfg.labelled_ray_fraction * cfg.rays_per_step)) if len(labelled) else 0
        loss = torch.full((), float("nan"))
        bar = _progress(progress and steps > 0)  # no "0/0 loss nan" where a loaded field is scored as it is
        task = bar.add_task(f"training {self.name}", total=steps, loss=float("nan"), rays=0.0) if bar else None
        t_start = time.perf_counter()
        self.model.train()
        # nerfstudio's samplers jitter with torch's global generator: seeded here, restored after.
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed * 1_000_003 + self.step)
                for i in range(steps):
                    self.run_callbacks(self.step, "BEFORE_TRAIN_ITERATION")
                    flat = torch.randint(data.n * hw, (cfg.rays_per_step - n_lab,), generator=gen, device=dev)
                    if n_lab:
                        flat = torch.cat([flat, labelled[torch.randint(len(labelled), (n_lab,), generator=gen, device=dev)]])
                    o, d = data.rays(flat)
                    bundle, _ = self._bundle(o, d, (flat // hw) % self.model.num_train_data)
                    lab = data.labels[flat]
                    batch = {"image": data.images[flat].float() / 255.0, "semantics": torch.where(lab >= 0, lab, IGNORE)[:, None]}
                    outputs = self.model(bundle)
                    losses = self.model.get_loss_dict(outputs, batch, self.model.get_metrics_dict(outputs, batch))
                    if not (lab >= 0).any():
                        del losses["semantics_loss"]  # the mean over no labelled ray is NaN
                    loss = sum(losses.values())
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    self.run_callbacks(self.step, "AFTER_TRAIN_ITERATION")
                    self.step += 1
                    if bar is not None and (i % 10 == 9 or i == steps - 1):
                        rate = (i + 1) * cfg.rays_per_step / (time.perf_counter() - t_start)
                        bar.update(task, completed=i + 1, loss=float(loss.detach()), rays=rate)
        finally:
            if bar is not None:
                bar.stop()
            self.model.eval()
        seconds = time.perf_counter() - t_start
        return TrainStats(
            steps=steps,
            seconds=seconds,
            rays_per_s=steps * cfg.rays_per_step / seconds if seconds > 0 else 0.0,
            samples_per_ray=float(self.samples_per_ray),
            final_loss=float(loss.detach()),
        )

    # ----- files -------------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        import yaml

        state = {
            "format": FORMAT,
            "config": asdict(self.config),
            "model_config": yaml.dump(self.model.config),
            "classes": self.classes,
            "keep": self.num_classes,
            "num_train_data": int(self.model.num_train_data),
            "transform": self.transform.cpu(),
            "scale": self.scale,
            "near": self.near,
            "far": self.far,
            "model": self.model.state_dict(),
            "step": self.step,
            "seed": self.seed,
            # Adam's moments, so that a loaded field trains on exactly (the rays' generator is seeded by the step)
            "optimizer": self._optimizer_state if self._optimizer is None else self._optimizer.state_dict(),
        }
        buf = io.BytesIO()
        torch.save(state, buf)
        atomic_write_bytes(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: Path, device: torch.device) -> "NerfstudioField":
        require_nerfstudio()
        path = Path(path)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, EOFError) as e:
            raise InputError(f"{path}: not a readable field checkpoint ({e})") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise InputError(f"{path}: not a 'nerfstudio' checkpoint")
        model = build_model(ConfigLoader.load(state["model_config"]), state["classes"], state["num_train_data"], state["seed"])
        model.load_state_dict(state["model"])
        cfg = config_from_dict(NerfstudioConfig, state["config"])
        field = cls(model, cfg, state["classes"], state["keep"], state["transform"].numpy(), state["scale"],
                    state["near"], state["far"], torch.device(device), state["seed"], state["step"])
        if field.step:  # the proposal weights' annealing is the sampler's state, not the weights'
            field.run_callbacks(field.step - 1, "BEFORE_TRAIN_ITERATION")
        field._optimizer_state = state.get("optimizer")
        return field
