"""`run --oracle person`: the run stops at every labelling step and goes on with --resume; a person
who labels as the ground truth does (through the page's HTTP API, then through label PNGs) gives
exactly the ground-truth oracle's run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from person import cli, ground_truth, label_through_api, run_args, write_label_pngs

from semal_plugin.labelling.server import start_in_thread
from semal_plugin.labelling.session import open_labelling
from semal_plugin.loop.oracle import NOT_LABELLED

TIMINGS = ("train_seconds", "eval_seconds", "score_seconds", "select_seconds")


def test_a_person_labelling_as_the_ground_truth_gives_the_ground_truth_run(tiny_scene_dir, tmp_path, capsys):
    gt_run, person = tmp_path / "gt", tmp_path / "person"
    assert cli(*run_args(tiny_scene_dir, gt_run, oracle="ground_truth")) == 0
    capsys.readouterr()

    # Round 0 waits for the random initial pool to be labelled: one sentence says how, nothing is trained.
    assert cli(*run_args(tiny_scene_dir, person)) == 0
    out = capsys.readouterr().out
    assert f"semal-plugin label --run {person}" in out and f"semal-plugin run --resume {person}" in out
    assert not (person / "rounds").exists() and not (person / "metrics.json").exists()
    assert np.array_equal(np.load(person / "initial.npy"), np.load(gt_run / "initial.npy"))

    # Step 0 through the page's HTTP API (the real server on a free port).
    gt = ground_truth(person)
    lab = open_labelling(person)
    assert lab.step == 0
    server, thread = start_in_thread(lab)
    try:
        assert label_through_api(server.url, gt) >= len(np.load(person / "initial.npy"))
    finally:
        server.shutdown()
        server.server_close()
    assert cli("run", "--resume", person) == 0
    out = capsys.readouterr().out
    assert "Round 1 waits for a person" in out
    assert np.array_equal(np.load(person / "rounds/0/selected.npy"), np.load(gt_run / "rounds/0/selected.npy"))

    # Step 1 through export -> label PNGs -> import.
    assert cli("label", "export", "--run", person, "--format", "png") == 0
    export = person / "label-export" / "1"
    names = write_label_pngs(export, gt, tmp_path / "pngs")
    assert cli("label", "import", "--run", person, "--labels", tmp_path / "pngs") == 0
    out = capsys.readouterr().out
    assert "recorded" in out and f"{len(np.load(person / 'rounds/0/selected.npy'))} of" in out, out
    assert cli("run", "--resume", person) == 0

    # The same pools and the same metrics; the labelled fraction is the same pixels over all
    # training pixels (a person's runs know no void pixels in advance) instead of non-void ones.
    assert np.array_equal(np.load(person / "pool.npz")["round_of"], np.load(gt_run / "pool.npz")["round_of"])
    mp, mg = (json.loads((r / "metrics.json").read_text()) for r in (person, gt_run))
    assert mp["dataset"] == mg["dataset"] | {"path": mp["dataset"]["path"]}
    valid, total = int((gt >= 0).sum()), gt.size
    for rp, rg in zip(mp["rounds"], mg["rounds"], strict=True):
        assert rp["labelled_fraction"] == pytest.approx(rg["labelled_fraction"] * valid / total, rel=1e-12)
        drop = set(TIMINGS) | {"labelled_fraction"}
        assert {k: v for k, v in rp.items() if k not in drop} == {k: v for k, v in rg.items() if k not in drop}
    assert len(mp["rounds"]) == 2 and mp["rounds"][1]["miou"] is not None
    assert names  # the step had frames to export


def test_resume_refuses_unlabelled_regions_and_allow_partial_takes_what_is_there(run_copy, capsys):
    lab = open_labelling(run_copy)
    first = int(lab.labeller.region_ids[0])
    t = int(lab.regions.frames[first])
    lab.labeller.label_region(t, first, 2)
    capsys.readouterr()
    assert cli("run", "--resume", run_copy) == 2
    err = capsys.readouterr().err
    assert f"{len(lab.labeller.region_ids) - 1} of the {len(lab.labeller.region_ids)} regions of labelling step 0 are not labelled" in err
    assert not (run_copy / "metrics.json").exists()

    assert cli("run", "--resume", run_copy, "--allow-partial") == 0
    m = json.loads((run_copy / "metrics.json").read_text())["rounds"][0]
    assert m["labelled_regions"] == len(lab.labeller.region_ids)  # every selected region is spent budget
    size = int(lab.regions.sizes[first])
    assert m["labelled_fraction"] == pytest.approx(size / lab.regions.maps.size)  # only the labelled one has pixels
    stored = json.loads((run_copy / "config.json").read_text())
    assert stored["oracle"] == "person"
    # the partial step stays as it was; labelling it later is allowed with --round 0
    assert (open_labelling(run_copy, 0).store.read(t) != NOT_LABELLED).sum() == size


def test_allow_partial_belongs_to_person_runs(tiny_scene_dir, tmp_path, capsys):
    assert cli(*run_args(tiny_scene_dir, tmp_path / "r", "--allow-partial", oracle="ground_truth")) == 2
    assert "--allow-partial applies only to --oracle person" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_old_config_json_without_the_new_keys_opens_as_a_ground_truth_run(stopped_run, tmp_path):
    from semal_plugin.loop.config import RunConfig

    d = json.loads((stopped_run / "config.json").read_text())
    old = {k: v for k, v in d.items() if k not in ("oracle", "classes", "allow_partial")}
    cfg = RunConfig.from_json(old | {"some_future_key": 1})
    assert (cfg.oracle, cfg.classes, cfg.allow_partial) == ("ground_truth", None, False)
    assert RunConfig.from_json(d).oracle == "person"


def test_more_rounds_on_a_finished_person_run_stop_at_the_new_step(tiny_scene_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert cli(*run_args(tiny_scene_dir, out, "--rounds", "1")) == 0
    s = open_labelling(out).labeller
    for r in s.region_ids:
        s.label_region(int(s.store.regions.frames[r]), int(r), 1)
    assert cli("run", "--resume", out) == 0
    assert not (out / "rounds/0/selected.npy").exists()  # the last round selects nothing
    capsys.readouterr()
    assert cli("run", "--resume", out, "--rounds", "2") == 0
    assert "Round 1 waits for a person" in capsys.readouterr().out
    assert (out / "rounds/0/selected.npy").exists() and not (out / "rounds/1").exists()
    assert len(json.loads((out / "metrics.json").read_text())["rounds"]) == 1
