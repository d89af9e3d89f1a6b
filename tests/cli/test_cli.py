"""The command line end to end: real scenes on disk, real training (tiny preset), exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from semal_plugin.cli.main import main
from semal_plugin.field import get_adapter


def cli(*args, capsys=None):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def test_info_json_is_one_object(tiny_scene_dir, capsys):
    assert cli("info", "--data", "replica", "--data-path", tiny_scene_dir, "--json") == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == {"train": 8, "test": 8}
    assert info["image_size"] == [64, 48]
    assert set(info["intrinsics"]) == {"fx", "fy", "cx", "cy"} and info["intrinsics"]["fx"] == pytest.approx(32.0)
    assert info["num_classes"] == len(info["classes"]) > 5
    assert sum(c["pixel_share"] for c in info["classes"]) == pytest.approx(1.0)


def test_bad_input_is_one_sentence_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "nope"
    assert cli("info", "--data", "replica", "--data-path", missing) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("semal-plugin: error:") and "nope" in err and "\n" not in err and "Traceback" not in err
    assert cli("run", "--model", "no_such_model", "--output", tmp_path / "r") == 2
    assert "unknown model 'no_such_model'" in capsys.readouterr().err
    assert cli("run", "--initial-fraction", "0", "--output", tmp_path / "r") == 2


def _run_args(scene_dir, out, strategy="maxmin", *extra):
    return ["run", "--model", "semantic_nerf", "--strategy", strategy, "--data", "replica", "--data-path", scene_dir,
            "--preset", "tiny", "--superpixels", "40", "--rounds", "3", "--output", out, "--no-progress", *extra]


def test_run_writes_the_run_directory_and_resumes(tiny_scene_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert cli(*_run_args(tiny_scene_dir, out)) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert [r["round"] for r in m["rounds"]] == [0, 1, 2]
    fr = [r["labelled_fraction"] for r in m["rounds"]]
    assert fr[0] < fr[1] < fr[2]
    assert all(0 <= r["miou"] <= 1 for r in m["rounds"])
    for key in ("labelled_regions", "per_class_iou", "accuracy", "train_seconds", "select_seconds"):
        assert key in m["rounds"][0]
    pool = np.load(out / "pool.npz")["round_of"]
    sel1 = np.load(out / "rounds/0/selected.npy")
    assert (pool[sel1] == 1).all() and (pool >= 0).sum() == m["rounds"][2]["labelled_regions"]
    # Running the same command again refuses to overwrite; --resume on a finished run changes nothing.
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert cli(*_run_args(tiny_scene_dir, out)) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert cli("run", "--resume", out, "--no-progress") == 0
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    # The export writes the selection and, with --onnx, the field that the onnx adapter renders.
    exp = tmp_path / "export"
    assert cli("export", "--run", out, "--round", "1", "--output", exp, "--onnx", "--device", "cpu") == 0
    assert (exp / "points.ply").is_file() and (exp / "cameras.ply").is_file()
    onnx_field = get_adapter("onnx").load(exp / "field.onnx", torch.device("cpu"))
    assert onnx_field.num_classes == json.loads((out / "metrics.json").read_text())["dataset"]["num_classes"]


def test_resume_after_a_stop_matches_an_uninterrupted_run(tiny_scene_dir, tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert cli(*_run_args(tiny_scene_dir, full, "entropy")) == 0
    assert cli(*_run_args(tiny_scene_dir, cut, "entropy")) == 0
    # Simulate a stop after round 1's selection: drop the last round's files and metrics row.
    m = json.loads((cut / "metrics.json").read_text())
    m["rounds"] = m["rounds"][:2]
    (cut / "metrics.json").write_text(json.dumps(m))
    (cut / "rounds/2/field.ckpt").unlink()
    assert cli("run", "--resume", cut, "--no-progress") == 0
    a = json.loads((full / "metrics.json").read_text())["rounds"]
    b = json.loads((cut / "metrics.json").read_text())["rounds"]
    assert [r["labelled_regions"] for r in a] == [r["labelled_regions"] for r in b]
    assert a[2]["miou"] == pytest.approx(b[2]["miou"], abs=1e-6)
    assert np.array_equal(np.load(full / "pool.npz")["round_of"], np.load(cut / "pool.npz")["round_of"])


def test_console_script_installed():
    exe = Path(sys.executable).parent / "semal-plugin"
    res = subprocess.run([str(exe), "bench", "select", "--strategy", "maxmin", "--regions", "3000", "--k", "150", "--json"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["regions"] == 3000 and out["k"] == 150 and out["seconds"] > 0


def test_run_refuses_a_model_that_cannot_train_before_writing_anything(tiny_scene_dir, tmp_path, capsys):
    out = tmp_path / "onnx-run"
    args = _run_args(tiny_scene_dir, out)
    args[args.index("semantic_nerf")] = "onnx"
    assert cli(*args) == 2
    assert "cannot train" in capsys.readouterr().err
    assert not out.exists()
