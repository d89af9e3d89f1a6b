"""`ns-train semal-nerf`, `semal-nerf-fast`, `semal-nerf-tiny`: the `nerfstudio` adapter's model as
ns-train methods (entry point `nerfstudio.method_configs`; docs/nerfstudio.md#ns-train-semal-nerf).
Importing this module imports nerfstudio.

One method per preset of the adapter (.field.NerfstudioField.presets: paper, fast, tiny), named as
nerfstudio names its sizes (nerfacto, nerfacto-big, nerfacto-huge), so that `ns-train semal-nerf-fast`
trains the field that `semal-plugin run --model nerfstudio --preset fast` trains: the same model class
(.model.SizedSemanticNerfWModel, which builds no LPIPS, so nothing is downloaded), the preset's grid,
proposal networks and samples, its rays a step, its steps, and semantic-nerfw's Adam (1e-2, eps 1e-15,
no schedule). `fast` and `tiny` train on the CPU without mixed precision; `semal-nerf` is
semantic-nerfw's size on nerfstudio's default device (a GPU).

What ns-train does otherwise, and the loop does not: nerfstudio's pixel sampler draws every batch
uniformly (the loop's CPU presets draw half of it from labelled pixels), and its masks drop
unlabelled pixels from the colour loss too (docs/nerfstudio.md#our-scenes-in-ns-train). The default
dataparser is `semal-data`, so `ns-train semal-nerf-tiny --data ROOM` reads a Replica-layout scene,
and `--data RUN` (or `semal-data --pool-from RUN`) a run's labelled pool, named after the run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nerfstudio.configs.base_config import ViewerConfig
from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManager, VanillaDataManagerConfig
from nerfstudio.data.datasets.semantic_dataset import SemanticDataset
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.pipelines.base_pipeline import VanillaPipelineConfig
from nerfstudio.plugins.types import MethodSpecification

from .dataparser import SemalDataParserConfig
from .field import NerfstudioConfig, NerfstudioField
from .loading import ns_model_config

METHODS = {"paper": "semal-nerf", "fast": "semal-nerf-fast", "tiny": "semal-nerf-tiny"}
"""preset -> ns-train method name"""


@dataclass
class SemalTrainerConfig(TrainerConfig):
    """nerfstudio's TrainerConfig, naming a `semal-data --pool-from RUN` experiment after the run
    (nerfstudio names it after --data, and "unnamed" without one)."""

    def set_experiment_name(self) -> None:
        parser = self.pipeline.datamanager.dataparser
        if self.experiment_name is None and self.pipeline.datamanager.data is None and getattr(parser, "pool_from", None) is not None:
            self.experiment_name = Path(parser.pool_from).resolve().name
        super().set_experiment_name()


def trainer_config(preset: str) -> TrainerConfig:
    """The ns-train method of the adapter's preset `preset` (module docstring)."""
    cfg: NerfstudioConfig = NerfstudioField.presets[preset]
    cpu = preset != "paper"
    trainer = SemalTrainerConfig(
        method_name=METHODS[preset],
        steps_per_eval_batch=500,
        steps_per_save=2000,
        max_num_iterations=cfg.steps,
        mixed_precision=not cpu,
        pipeline=VanillaPipelineConfig(
            datamanager=VanillaDataManagerConfig(
                _target=VanillaDataManager[SemanticDataset],
                dataparser=SemalDataParserConfig(),
                train_num_rays_per_batch=cfg.rays_per_step,
                eval_num_rays_per_batch=cfg.rays_per_step if cpu else 8192,
            ),
            model=ns_model_config(cfg),
        ),
        optimizers={
            "proposal_networks": {"optimizer": AdamOptimizerConfig(lr=cfg.lr, eps=1e-15), "scheduler": None},
            "fields": {"optimizer": AdamOptimizerConfig(lr=cfg.lr, eps=1e-15), "scheduler": None},
        },
        viewer=ViewerConfig(num_rays_per_chunk=cfg.render_chunk_rays),
        vis="viewer",
    )
    if cpu:
        trainer.machine.device_type = "cpu"
    return trainer


def _spec(preset: str, what: str) -> MethodSpecification:
    return MethodSpecification(config=trainer_config(preset), description=f"semal-plugin's nerfstudio field, {what} (no LPIPS download)")


semal_nerf = _spec("paper", "semantic-nerfw's size (a GPU run)")
semal_nerf_fast = _spec("fast", "the `fast` preset's size (CPU)")
semal_nerf_tiny = _spec("tiny", "the `tiny` preset's size (CPU, tests)")
