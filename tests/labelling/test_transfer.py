"""`label export` / `label import`: the manifest and files another tool needs, and label PNGs from
any tool checked (size, class values, frames of the step) before anything is recorded."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from person import cli, ground_truth, write_label_pngs

from semal_plugin.labelling.session import open_labelling
from semal_plugin.loop.oracle import NOT_LABELLED


def test_export_writes_images_masks_regions_and_a_manifest(run_copy):
    assert cli("label", "export", "--run", run_copy, "--output", run_copy / "ex") == 0
    m = json.loads((run_copy / "ex" / "manifest.json").read_text())
    lab = open_labelling(run_copy)
    assert m["step"] == 0 and m["image_size"] == list(lab.scene.image_size)
    assert [c["value"] for c in m["classes"]] == list(range(1, lab.scene.num_classes + 1))
    assert sorted(r for f in m["frames"] for r in f["region_ids"]) == sorted(lab.labeller.region_ids.tolist())
    for f in m["frames"]:
        mask = cv2.imread(str(run_copy / "ex" / f["mask"]), cv2.IMREAD_UNCHANGED)
        local = cv2.imread(str(run_copy / "ex" / f["regions"]), cv2.IMREAD_UNCHANGED)
        maps = lab.regions.maps[f["frame"]]
        assert np.array_equal(mask == 255, np.isin(maps, f["region_ids"]))
        for i, r in enumerate(f["region_ids"]):
            assert np.array_equal(local == i + 1, maps == r)
        image = cv2.cvtColor(cv2.imread(str(run_copy / "ex" / f["image"])), cv2.COLOR_BGR2RGB)
        assert np.array_equal(image, lab.image(f["frame"]))
    assert (run_copy / "ex" / "labelmap.txt").read_text().splitlines()[1] == "background:0,0,0::"


def test_import_takes_only_the_steps_pixels_and_lists_missing_frames(run_copy, tmp_path, capsys):
    gt = ground_truth(run_copy)
    assert cli("label", "export", "--run", run_copy) == 0
    names = write_label_pngs(run_copy / "label-export" / "0", gt, tmp_path / "pngs")
    (tmp_path / "pngs" / f"{names[-1]}.png").unlink()
    capsys.readouterr()
    assert cli("label", "import", "--run", run_copy, "--labels", tmp_path / "pngs") == 0
    assert f"no label file for {names[-1]}" in capsys.readouterr().out
    lab = open_labelling(run_copy)
    s = lab.labeller
    for t in s.frames:
        labels, in_step = lab.store.read(t), s.in_step[lab.regions.maps[t]]
        if lab.frame_names[t] == names[-1]:
            assert (labels == NOT_LABELLED).all()
        else:
            assert np.array_equal(labels[in_step], gt[t][in_step]) and (labels[~in_step] == NOT_LABELLED).all()


def test_import_reads_colour_pngs_with_the_manifests_colours(run_copy, tmp_path):
    gt = ground_truth(run_copy)
    assert cli("label", "export", "--run", run_copy) == 0
    m = json.loads((run_copy / "label-export" / "0" / "manifest.json").read_text())
    colours = np.array([[0, 0, 0]] + [c["colour"] for c in m["classes"]], np.uint8)  # black = void
    (tmp_path / "cvat" / "SegmentationClass").mkdir(parents=True)
    for f in m["frames"]:
        rgb = colours[gt[f["frame"]] + 1]
        cv2.imwrite(str(tmp_path / "cvat" / "SegmentationClass" / f["labels"]), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert cli("label", "import", "--run", run_copy, "--labels", tmp_path / "cvat") == 0
    lab = open_labelling(run_copy, 0)
    for t in lab.labeller.frames:
        in_step = lab.labeller.in_step[lab.regions.maps[t]]
        assert np.array_equal(lab.store.read(t)[in_step], gt[t][in_step])


@pytest.mark.parametrize("break_it, expect", [
    (lambda a: cv2.resize(a, (a.shape[1] + 1, a.shape[0]), interpolation=cv2.INTER_NEAREST), "the label image is"),
    (lambda a: np.full_like(a, 200), "is no class: the run has"),
    (lambda a: np.dstack([a, a, a]) * 0 + 7, "is no class colour"),
])  # fmt: skip
def test_a_bad_png_records_nothing(run_copy, tmp_path, capsys, break_it, expect):
    gt = ground_truth(run_copy)
    assert cli("label", "export", "--run", run_copy) == 0
    names = write_label_pngs(run_copy / "label-export" / "0", gt, tmp_path / "pngs")
    bad = tmp_path / "pngs" / f"{names[-1]}.png"
    cv2.imwrite(str(bad), break_it(cv2.imread(str(bad), cv2.IMREAD_UNCHANGED)).astype(np.uint8))
    capsys.readouterr()
    assert cli("label", "import", "--run", run_copy, "--labels", tmp_path / "pngs") == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and str(bad) in err and "\n" not in err
    assert not any((run_copy / "labels").glob("frame_*.npy"))  # the good files were not taken either
