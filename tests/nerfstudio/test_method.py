"""`ns-train semal-nerf[-fast|-tiny]` (semal_plugin.integrations.nerfstudio.method): the adapter's
presets as registered ns-train methods, run as users run them (the console script, in a
subprocess, on the CPU), building no LPIPS, so nothing is downloaded."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from extras import extra

extra("nerfstudio", "nerfstudio")

from semal_plugin.integrations.nerfstudio.field import NerfstudioField  # noqa: E402
from semal_plugin.integrations.nerfstudio.loading import ns_model_config, read_trainer_config  # noqa: E402
from semal_plugin.integrations.nerfstudio.method import METHODS  # noqa: E402
from semal_plugin.scene import load_scene  # noqa: E402

NS_TRAIN = Path(sys.executable).parent / "ns-train"
QUICK = ["--vis", "tensorboard", "--max-num-iterations", "4", "--steps-per-eval-image", "2", "--steps-per-eval-batch", "2"]


def console(script: str, args: list, cwd: Path, torch_home: Path) -> subprocess.CompletedProcess:
    """A nerfstudio console script as a user runs it, with an empty TORCH_HOME (where torchvision
    would put downloaded weights)."""
    env = os.environ | {"TORCH_HOME": str(torch_home), "OMP_NUM_THREADS": "1"}
    exe = Path(sys.executable).parent / script
    return subprocess.run([str(exe), *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_every_preset_is_a_registered_method_of_its_sizes():
    from nerfstudio.plugins.registry import discover_methods

    methods, descriptions = discover_methods()
    for preset, name in METHODS.items():
        cfg = NerfstudioField.presets[preset]
        trainer = methods[name]
        assert trainer.method_name == name and "no LPIPS download" in descriptions[name]
        assert trainer.pipeline.model == ns_model_config(cfg)
        assert trainer.max_num_iterations == cfg.steps
        assert trainer.pipeline.datamanager.train_num_rays_per_batch == cfg.rays_per_step
        assert {g["optimizer"].lr for g in trainer.optimizers.values()} == {cfg.lr}
        assert trainer.machine.device_type == ("cuda" if preset == "paper" else "cpu")


def test_ns_train_semal_nerf_tiny_trains_without_a_network_and_the_adapter_loads_it(tiny_scene_dir, tmp_path):
    """`ns-train semal-nerf-tiny ... semal-data --kind replica`, evaluation images included (where
    semantic-nerfw computes LPIPS): no weights downloaded, an output that the adapter scores."""
    home = tmp_path / "torch-home"
    home.mkdir()
    done = console("ns-train", ["semal-nerf-tiny", "--output-dir", tmp_path / "outputs", "--timestamp", "t", *QUICK,
                                "--data", tiny_scene_dir, "semal-data", "--kind", "replica"], tmp_path, home)
    assert done.returncode == 0, done.stderr[-3000:]
    assert not any(home.rglob("*")), "something was downloaded into TORCH_HOME"
    config = tmp_path / "outputs" / Path(tiny_scene_dir).name / "semal-nerf-tiny" / "t" / "config.yml"
    trainer = read_trainer_config(config)
    tiny = NerfstudioField.presets["tiny"]
    assert trainer.pipeline.model.num_levels == tiny.num_levels and trainer.pipeline.model.log2_hashmap_size == tiny.log2_hashmap_size
    assert [a["max_res"] for a in trainer.pipeline.model.proposal_net_args_list] == list(tiny.proposal_max_res)
    scene = load_scene("replica", tiny_scene_dir)
    field = NerfstudioField.create(scene, dataclasses.replace(tiny, nerfstudio_config=str(config), steps=0), torch.device("cpu"), seed=0)
    assert field.step == 3
    # the proposal networks are the preset's small ones, not HashMLPDensityField's 8 levels of 2^18
    grid = field.model.proposal_networks[0].encoding
    assert sum(p.numel() for p in grid.parameters()) < 5 * 2**12 * 2 + 1
    out = field.render_frame(scene, int(scene.test_ids[0]))
    assert torch.isfinite(out.logits).all() and out.logits.std() > 0 and np.isfinite(out.depth.numpy()).all()


def test_model_sizes_read_back_what_ns_model_config_was_given():
    from semal_plugin.integrations.nerfstudio.loading import model_sizes

    for cfg in NerfstudioField.presets.values():
        sizes = model_sizes(ns_model_config(cfg))
        assert sizes == {k: getattr(cfg, k) for k in sizes}
    # nerfstudio's own semantic-nerfw: the proposal networks at HashMLPDensityField's defaults, whatever its list says
    from nerfstudio.models.semantic_nerfw import SemanticNerfWModelConfig

    sizes = model_sizes(SemanticNerfWModelConfig(proposal_net_args_list=[{"num_levels": 2, "max_res": 8, "log2_hashmap_size": 4, "hidden_dim": 4}] * 2))
    assert (sizes["proposal_num_levels"], sizes["proposal_max_res"], sizes["proposal_hidden_dim"]) == (8, (1024, 1024), 64)
