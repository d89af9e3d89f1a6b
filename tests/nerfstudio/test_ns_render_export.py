"""`export selection --run RUN --nerfstudio` (semal_plugin.integrations.nerfstudio.export): a round's
field as an ns-train output folder, which nerfstudio's own `ns-render` console script draws as the
adapter renders it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from extras import extra

extra("nerfstudio", "nerfstudio")

from test_method import console  # noqa: E402

from semal_plugin.cli.main import main  # noqa: E402
from semal_plugin.integrations.nerfstudio.field import NerfstudioField  # noqa: E402
from semal_plugin.integrations.nerfstudio.loading import read_trainer_config  # noqa: E402
from semal_plugin.loop.rundir import open_run  # noqa: E402


def run_cli(args) -> int:
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def test_ns_render_draws_an_exported_round_as_the_adapter_renders_it(tiny_scene_dir, tmp_path):
    run = tmp_path / "ns-run"
    assert run_cli(["run", "--model", "nerfstudio", "--preset", "tiny", "--strategy", "random", "--data", "replica",
                    "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "2", "--output", run,
                    "--no-progress", "--model-config.steps", "5"]) == 0
    assert run_cli(["export", "--run", run, "--round", "0", "--nerfstudio", "--device", "cpu"]) == 0
    config = run / "export" / "round0" / "nerfstudio" / run.name / "semal-nerf-tiny" / "round0" / "config.yml"
    trainer = read_trainer_config(config)
    assert trainer.pipeline.datamanager.dataparser.pool_from == run.resolve() and trainer.pipeline.datamanager.dataparser.pool_round == 0
    assert [p.name for p in (config.parent / "nerfstudio_models").iterdir()] == ["step-000000004.ckpt"]
    home = tmp_path / "torch-home"
    home.mkdir()
    out = tmp_path / "renders"
    done = console("ns-render", ["dataset", "--load-config", config, "--output-path", out, "--split", "test",
                                 "--rendered-output-names", "rgb", "--image-format", "png", "--downscale-factor", "2"], tmp_path, home)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert not any(home.rglob("*"))
    opened = open_run(run, device="cpu")
    field = NerfstudioField.load(run / "rounds" / "0" / "field.ckpt", torch.device("cpu"))
    w, h = opened.scene.image_size
    half = opened.scene.resized(w // 2, h // 2)
    frame = int(half.test_ids[1])
    drawn = cv2.cvtColor(cv2.imread(str(out / "test" / "rgb" / f"{half.frame_names[frame]}.png")), cv2.COLOR_BGR2RGB)
    assert drawn.shape == (h // 2, w // 2, 3)
    ours = field.render_frame(half, frame).rgb.reshape(h // 2, w // 2, 3).numpy() * 255
    assert np.abs(drawn - ours).max() <= 1.0 + 1e-3, np.abs(drawn - ours).max()  # PNG rounding only
    assert drawn.std() > 1
