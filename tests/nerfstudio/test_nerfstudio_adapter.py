"""The `nerfstudio` adapter beyond the contract suite (tests/adapters/test_contract.py runs that on
it too): the loop trains it and its held-out mIoU rises with labels, an ns-train output loads and
renders as nerfstudio renders it, and the set-up left nerfstudio's libraries and ours importable."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from extras import extra

extra("nerfstudio", "nerfstudio")

from semal_plugin.integrations.nerfstudio.field import NerfstudioField  # noqa: E402
from semal_plugin.integrations.nerfstudio.loading import checkpoint_globals, without_lpips  # noqa: E402
from semal_plugin.cli.main import main  # noqa: E402
from semal_plugin.scene import load_scene  # noqa: E402

CPU = torch.device("cpu")


def test_the_set_up_left_opencv_contrib_and_an_importable_torchvision():
    import cv2
    import torchvision.ops

    # nerfstudio's pin of opencv-python-headless overwrites contrib's cv2/ unless the set-up puts it back.
    assert callable(getattr(getattr(cv2, "ximgproc", None), "createSuperpixelSEEDS", None)), cv2.__file__
    boxes = torch.tensor([[0.0, 0, 1, 1], [0, 0, 1, 1]])
    assert torchvision.ops.nms(boxes, torch.tensor([0.9, 0.8]), 0.5).tolist() == [0]


def run_cli(args) -> int:
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def test_the_loop_trains_it_and_held_out_miou_rises_with_labels(tiny_scene_dir, tmp_path):
    out = tmp_path / "run"
    code = run_cli(["run", "--model", "nerfstudio", "--preset", "tiny", "--strategy", "random", "--data", "replica",
                    "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "2", "--initial-fraction", "0.05",
                    "--round-fraction", "0.6", "--output", out, "--no-progress"])
    assert code == 0
    rounds = json.loads((out / "metrics.json").read_text())["rounds"]
    print("mIoU by round:", [(round(r["labelled_fraction"], 3), round(r["miou"], 3)) for r in rounds])
    assert rounds[1]["labelled_fraction"] > 5 * rounds[0]["labelled_fraction"]
    assert rounds[1]["miou"] > rounds[0]["miou"] + 0.05, rounds
    # export draws the run's field (it loads the round's checkpoint through the adapter)
    assert run_cli(["export", "--run", out, "--round", "0", "--device", "cpu"]) == 0
    assert any((out / "export" / "round0").rglob("*.png"))


@pytest.fixture(scope="module")
def scene(tiny_scene_dir):
    return load_scene("replica", tiny_scene_dir)


def loaded(ns_output: Path, scene, **changes) -> NerfstudioField:
    cfg = dataclasses.replace(NerfstudioField.presets["tiny"], nerfstudio_config=str(ns_output), **changes)
    return NerfstudioField.create(scene, cfg, CPU, seed=0)


def test_an_ns_train_output_renders_as_nerfstudio_renders_it(ns_output, scene, monkeypatch):
    """The same pixels through our adapter (our OpenCV world rays) and through nerfstudio's own
    loading (eval_setup) and camera rendering give the same logits, and our camera-z depth is
    nerfstudio's depth along its unit directions, divided by the direction's norm and the scale."""
    from nerfstudio.model_components.renderers import DepthRenderer
    from nerfstudio.utils.eval_utils import eval_setup

    field = loaded(ns_output, scene, steps=0)
    assert field.step == 4 - 1 and field.num_classes == scene.num_classes and field.classes[-1] == "unlabelled"
    monkeypatch.chdir(ns_output.parent)
    with without_lpips(), torch.serialization.safe_globals(checkpoint_globals()):
        _, pipeline, _, _ = eval_setup(ns_output)
    model = pipeline.model
    model.renderer_depth = DepthRenderer(method="expected")  # what the adapter renders (its docstring)
    cameras = pipeline.datamanager.eval_dataset.cameras
    scale = pipeline.datamanager.train_dataparser_outputs.dataparser_scale
    w, h = scene.image_size
    for i in (0, 5):
        frame = int(scene.test_ids[i])
        ns = model.get_outputs_for_camera(cameras[i : i + 1])
        norms = cameras[i : i + 1].generate_rays(camera_indices=0, keep_shape=True).metadata["directions_norm"]
        ours = field.render_frame(scene, frame)
        torch.testing.assert_close(ours.logits.reshape(h, w, -1), ns["semantics"][..., : scene.num_classes], atol=1e-4, rtol=1e-4)
        ns_depth = (ns["depth"] / (norms * scale))[..., 0].clamp(max=scene.far)
        torch.testing.assert_close(ours.depth.reshape(h, w), ns_depth, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(ours.rgb.reshape(h, w, 3), ns["rgb"], atol=1e-4, rtol=1e-4)
    assert ours.depth.std() > 0 and ours.logits.std() > 0


def test_training_an_output_goes_on_from_its_weights_and_step(ns_output, scene, tmp_path):
    field = loaded(ns_output, scene, steps=5, rays_per_step=64)
    before = field.render_frame(scene, int(scene.test_ids[0]))
    stats = field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
    assert field.step == 3 + 5 and np.isfinite(stats.final_loss)
    after = field.render_frame(scene, int(scene.test_ids[0]))
    assert not torch.equal(before.logits, after.logits)
    field.save(tmp_path / "field.ckpt")
    back = NerfstudioField.load(tmp_path / "field.ckpt", CPU)
    assert back.step == 8 and torch.equal(back.render_frame(scene, int(scene.test_ids[0])).logits, after.logits)


def test_a_batch_without_labelled_rays_trains_colour_only(scene):
    cfg = dataclasses.replace(NerfstudioField.presets["tiny"], steps=3, rays_per_step=64)
    field = NerfstudioField.create(scene, cfg, CPU, seed=0)
    stats = field.fit(scene, np.full((len(scene.train_ids), *scene.labels.shape[1:]), -1, np.int64), progress=False)
    assert np.isfinite(stats.final_loss) and field.step == 3


def test_a_loaded_field_is_recorded_at_its_own_sizes_and_scored_without_a_bar(ns_output, tiny_scene_dir, tmp_path, capsys):
    """config.json (and the round's checkpoint) of a run that scores an ns-train output holds the
    loaded model's sizes, not the preset's; with 0 steps no progress bar says "0/0 loss nan"."""
    out = tmp_path / "run"
    code = run_cli(["run", "--model", "nerfstudio", "--preset", "tiny", "--strategy", "random", "--data", "replica",
                    "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "1", "--output", out,
                    "--model-config.nerfstudio-config", ns_output, "--model-config.steps", "0"])
    printed = capsys.readouterr().out
    assert code == 0
    assert "0/0" not in printed and "loss nan" not in printed, printed
    stored = json.loads((out / "config.json").read_text())["model_config"]
    # tests/ns_train.py's sizes; semantic-nerfw builds its proposal networks at HashMLPDensityField's defaults
    assert (stored["num_levels"], stored["log2_hashmap_size"], stored["max_res"]) == (4, 12, 64)
    assert stored["num_proposal_samples_per_ray"] == [16, 8] and stored["num_nerf_samples_per_ray"] == 8
    assert (stored["proposal_num_levels"], stored["proposal_max_res"], stored["proposal_log2_hashmap_size"]) == (8, [1024, 1024], 18)
    field = NerfstudioField.load(out / "rounds" / "0" / "field.ckpt", CPU)
    assert field.config.num_levels == 4 and field.model.config.num_levels == 4
