"""One round of the loop through ns-train (docs/nerfstudio.md#a-users-field-chooses-the-next-round):
a run's pool trained with the `ns-train` console script (`semal-data --pool-from RUN`), and that
field brought back with `run --resume RUN --model-config.nerfstudio-config` to choose the run's next
round, which the run directory records."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest
import torch

from extras import extra

extra("nerfstudio", "nerfstudio")

from test_method import QUICK, console  # noqa: E402

from semal_plugin.cli.main import main  # noqa: E402
from semal_plugin.integrations.nerfstudio.field import NerfstudioField  # noqa: E402
from semal_plugin.loop.controller import budget  # noqa: E402
from semal_plugin.loop.pool import LabelledPool  # noqa: E402
from semal_plugin.loop.rundir import open_run  # noqa: E402
from semal_plugin.loop.scoring import score_pool  # noqa: E402
from semal_plugin.strategies.base import get_strategy  # noqa: E402


def run_cli(args) -> int:
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def test_a_field_trained_with_ns_train_on_the_pool_chooses_the_next_round(tiny_scene_dir, tmp_path):
    run = tmp_path / "room-run"
    assert run_cli(["run", "--model", "nerfstudio", "--preset", "tiny", "--strategy", "entropy", "--data", "replica",
                    "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "1", "--output", run,
                    "--no-progress", "--model-config.steps", "5"]) == 0
    stored = json.loads((run / "config.json").read_text())
    home = tmp_path / "torch-home"
    home.mkdir()
    t0 = time.perf_counter()
    done = console("ns-train", ["semal-nerf-tiny", "--output-dir", tmp_path / "outputs", "--timestamp", "t", *QUICK,
                                "semal-data", "--pool-from", run], tmp_path, home)
    assert done.returncode == 0, done.stderr[-3000:]
    config = tmp_path / "outputs" / run.name / "semal-nerf-tiny" / "t" / "config.yml"  # named after the run
    assert config.is_file()
    assert run_cli(["run", "--resume", run, "--rounds", "2", "--model-config.nerfstudio-config", config,
                    "--model-config.steps", "0", "--no-progress"]) == 0
    print(f"ns-train on the pool and the resumed round: {time.perf_counter() - t0:.1f} s")
    rows = json.loads((run / "metrics.json").read_text())["rounds"]
    assert len(rows) == 2
    chosen_by = rows[0]["selected_by"]
    assert chosen_by["model"] == "nerfstudio" and chosen_by["model_config"]["nerfstudio_config"] == str(config)
    assert chosen_by["model_config"]["steps"] == 0 and 0 <= chosen_by["miou"] <= 1
    assert "selected_by" not in rows[1]
    after = json.loads((run / "config.json").read_text())
    assert after == stored | {"rounds": 2}  # the run's own config: only the rounds it was given
    # The selection is the one that field makes: the same scores and strategy on the round-0 pool.
    opened = open_run(run, device="cpu")
    cfg = opened.config
    field = NerfstudioField.create(opened.scene, dataclasses.replace(cfg.model_config, nerfstudio_config=str(config), steps=0),
                                   torch.device("cpu"), cfg.seed)
    pool = LabelledPool(opened.regions.num_regions)
    pool.add(np.load(run / "initial.npy"), 0)
    strategy = get_strategy(cfg.strategy)
    stats = score_pool(field, opened.scene, opened.regions, pool.labelled, strategy.needs, cfg.pixels_per_region, seed=cfg.seed)
    expect = strategy.select(stats, budget(cfg.round_fraction, opened.regions.num_regions), np.random.default_rng([cfg.seed, 0]))
    assert np.array_equal(np.load(run / "rounds" / "0" / "selected.npy"), expect)
    assert (opened.pool_round_of == 1).sum() == len(expect)
