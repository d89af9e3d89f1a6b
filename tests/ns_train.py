"""`ns-train semantic-nerfw ... semal-data` in this process, at a test's size: nerfstudio's own
command line (tyro over its method configs, our dataparser among them) and its own trainer.

The only changes to what a user runs: a few iterations on the CPU, no viewer or evaluation, and
LPIPS left out while the model is built (its weights would be downloaded; semal_plugin.integrations.nerfstudio.loading).
A learning-rate scheduler is added, as nerfacto has one, so the checkpoint holds the scheduler state
that torch.load(weights_only=True) needs to be told about.
"""

from __future__ import annotations

from pathlib import Path

TINY = ["--machine.device-type", "cpu", "--vis", "tensorboard", "--max-num-iterations", "4", "--mixed-precision", "False",
        "--steps-per-eval-batch", "0", "--steps-per-eval-image", "0", "--steps-per-eval-all-images", "0",
        "--viewer.quit-on-train-completion", "True", "--pipeline.model.num-levels", "4", "--pipeline.model.log2-hashmap-size", "12",
        "--pipeline.model.max-res", "64", "--pipeline.model.num-proposal-samples-per-ray", "16", "8",
        "--pipeline.model.num-nerf-samples-per-ray", "8", "--pipeline.datamanager.train-num-rays-per-batch", "256",
        "--pipeline.datamanager.eval-num-rays-per-batch", "256"]


def ns_train(output_dir: Path, args: list[str], method: str = "semantic-nerfw") -> Path:
    """Train `method` with `args` (ns-train's options, then `semal-data ...`); returns its config.yml."""
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion
    from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
    from nerfstudio.scripts import train

    from semal_plugin.integrations.nerfstudio.loading import without_lpips

    config = tyro.cli(AnnotatedBaseConfigUnion, args=[method, "--output-dir", str(output_dir), "--timestamp", "test", *TINY, *args])
    for group in config.optimizers.values():
        group["scheduler"] = ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=1000)
    with without_lpips():
        train.main(config)
    return config.get_base_dir() / "config.yml"
