"""Scenes without any semantic labels load for --oracle person, take their classes from --classes
(or the scene's class file), and report no mIoU (null) when no held-out labels exist."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from person import cli, run_args
from scene_files import write_nerfstudio

from semal_plugin.errors import InputError
from semal_plugin.labelling.session import open_labelling
from semal_plugin.scene import load_nerfstudio, load_replica

CLASSES = {"1": "wall", "4": "floor", "9": "chair"}


@pytest.fixture
def bare_room(tiny_scene_dir, tmp_path):
    scene = tmp_path / "bare"
    shutil.copytree(tiny_scene_dir, scene)
    shutil.rmtree(scene / "Sequence_1" / "semantic_class")
    (scene / "classes.json").unlink()  # no class names beside the scene either
    (tmp_path / "classes.json").write_text(json.dumps(CLASSES))
    return scene


def test_a_replica_scene_without_labels_runs_with_a_person_and_reports_no_miou(bare_room, tmp_path, capsys):
    out, classes = tmp_path / "run", tmp_path / "classes.json"
    assert cli(*run_args(bare_room, out, "--rounds", "1")) == 2  # no class list anywhere
    assert "so its classes must come from --classes" in capsys.readouterr().err
    assert cli(*run_args(bare_room, out, "--rounds", "1", oracle="ground_truth") + ["--classes", classes]) == 2
    assert "semantic_class_0.png: missing" in capsys.readouterr().err  # the ground truth needs labels

    assert cli(*run_args(bare_room, out, "--rounds", "1", "--classes", classes)) == 0
    lab = open_labelling(out)
    assert lab.scene.class_names == ["wall", "floor", "chair"] and lab.scene.class_ids == [1, 4, 9]
    assert (lab.scene.labels == -1).all()
    s = lab.labeller
    for r in s.region_ids:
        s.label_region(int(lab.regions.frames[r]), int(r), int(r) % 3)
    assert cli("run", "--resume", out) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["dataset"]["class_names"] == ["wall", "floor", "chair"]
    row = m["rounds"][0]
    assert row["miou"] is None and row["accuracy"] is None and row["psnr"] is not None
    assert row["labelled_fraction"] == pytest.approx(lab.regions.sizes[s.region_ids].sum() / lab.regions.maps.size)


def test_a_nerfstudio_scene_without_semantics_loads_only_when_labels_are_optional(tmp_path):
    root = tmp_path / "ns"
    write_nerfstudio(root)
    meta = json.loads((root / "transforms.json").read_text())
    for fr in meta["frames"]:
        fr.pop("semantic_path", None)
    (root / "transforms.json").write_text(json.dumps(meta))
    shutil.rmtree(root / "semantics")
    with pytest.raises(InputError, match="file not found"):
        load_nerfstudio(root)
    scene = load_nerfstudio(root, labels_optional=True)
    assert (scene.labels == -1).all()
    assert scene.class_names == ["person", "marker", "table"]  # panoptic_classes.json, void_id 0 left out
    (tmp_path / "c.json").write_text(json.dumps({"2": "marker", "7": "lamp"}))
    scene = load_nerfstudio(root, labels_optional=True, classes_file=tmp_path / "c.json")
    assert scene.class_ids == [2, 7] and scene.class_names == ["marker", "lamp"]


def test_a_labelled_scene_loads_as_before_with_labels_optional(tiny_scene_dir):
    a, b = load_replica(tiny_scene_dir), load_replica(tiny_scene_dir, labels_optional=True)
    assert np.array_equal(a.labels, b.labels) and a.class_names == b.class_names
