"""`export labels`: the labelled scene at the scene's own size, given labels winning over the
field's, in formats that load back as scenes, with a semantic 3D map."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import torch

from semal_plugin.cli.main import main
from semal_plugin.loop.rundir import open_run
from semal_plugin.loop.config import source_scene
from semal_plugin.scene import load_nerfstudio, load_replica, load_scannet
from semal_plugin.tools.export_labels import NOT_LABELLED, compose, export_labels
from semal_plugin.tools.viewer import view_labels


def cli(args):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


@pytest.fixture(scope="module")
def small_run(tiny_scene_dir, tmp_path_factory) -> Path:
    """A 2-round run on the 64x48 room at a working width of 32: the export renders at twice the
    working size."""
    out = tmp_path_factory.mktemp("labels") / "run"
    assert cli(["run", "--model", "semantic_nerf", "--preset", "tiny", "--strategy", "random", "--data", "replica",
                "--data-path", tiny_scene_dir, "--superpixels", "20", "--rounds", "2", "--output", out, "--no-progress",
                "--model-config.steps", "30", "--model-config.image-width", "32"]) == 0
    return out


def read(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def test_compose_known_answers():
    logits = torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 9.0, 0.0], [0.0, 0.0, 1.0]])
    given = np.array([[NOT_LABELLED, NOT_LABELLED], [2, -1]], np.int16)
    labels, conf = compose(logits, given, "entropy")
    np.testing.assert_array_equal(labels, [[0, 0], [2, -1]])  # argmax where nothing was given; given wins, void too
    assert conf[1, 0] == conf[1, 1] == 255 and conf[0, 1] == 0  # given: certain; uniform logits: entropy log C
    p = torch.softmax(logits[0], -1)
    assert conf[0, 0] == round(255 * (1 + float((p * p.log()).sum()) / math.log(3)))
    _, top = compose(logits, given, "softmax")
    assert top[0, 0] == round(255 * float(p.max())) and top[0, 1] == round(255 / 3)


def expected_labels(run_dir: Path, k: int):
    """Per frame name: the scene's raw ids inside round k's pooled regions (scaled from the working
    size), the field's argmax rendered at the scene's size elsewhere."""
    run = open_run(run_dir, device="cpu")
    scene = source_scene(run.config)
    field = run.field(k)
    raw = np.asarray(scene.class_ids)
    w, h = scene.image_size
    pooled = (run.pool_round_of >= 0) & (run.pool_round_of <= k)
    out, given = {}, {}
    for fid in np.sort(np.r_[scene.train_ids, scene.test_ids]):
        pred = field.render_frame(scene, int(fid)).logits.argmax(-1).numpy().reshape(h, w)
        mask = np.zeros((h, w), bool)
        if fid in scene.train_ids:
            t = int(np.flatnonzero(scene.train_ids == fid)[0])
            mask = pooled[cv2.resize(run.regions.maps[t], (w, h), interpolation=cv2.INTER_NEAREST)]
        lab = np.where(mask, scene.labels[fid], pred)
        out[scene.frame_names[fid]] = np.where(lab >= 0, raw[np.clip(lab, 0, None)], 0)
        given[scene.frame_names[fid]] = int(mask.sum())
    return out, given, scene


def test_given_labels_win_and_the_rest_is_the_fields_argmax(small_run, tmp_path):
    out, legend = export_labels(small_run, round=1, out_dir=tmp_path / "labels", device="cpu", progress=False)
    want, given, scene = expected_labels(small_run, 1)
    assert legend["size"] == [64, 48] and scene.image_size == (64, 48)
    seq = out / "Sequence_1"
    for name, lab in want.items():
        i = int(name.removeprefix("rgb_"))
        np.testing.assert_array_equal(read(seq / "semantic_class" / f"semantic_class_{i}.png"), lab, err_msg=name)
        conf = read(out / "confidence" / f"{name}.png")
        assert conf.shape == (48, 64) and conf.dtype == np.uint8
    rows = {r["frame"]: r for r in legend["per_frame"]}
    assert {n: r["given"] + r["given_void"] for n, r in rows.items()} == given
    assert sum(given.values()) > 0 and all(r["given"] + r["given_void"] + r["predicted"] == 64 * 48 for r in rows.values())
    agree = legend["agreement_with_scene_labels"]
    assert set(agree) == {"train_unlabelled", "train", "test"} and 0 <= agree["test"]["miou"] <= 1
    review = json.loads((out / "review.json").read_text())
    assert review["regions"] and all(r["mean_confidence"] <= s["mean_confidence"] for r, s in zip(review["regions"], review["regions"][1:]))


def test_replica_export_loads_back_and_trains(small_run, tmp_path):
    out, _ = export_labels(small_run, out_dir=tmp_path / "rep", device="cpu", progress=False, fuse=False)
    want, _, scene = expected_labels(small_run, 1)
    back = load_replica(out, train_stride=1, test_offset=None)
    assert sorted(back.frame_names) == sorted(want) and back.image_size == scene.image_size
    for j, name in enumerate(back.frame_names):  # the loaded labels are the exported maps, pixel for pixel
        raw = np.asarray(back.class_ids)[np.clip(back.labels[j], 0, None)]
        np.testing.assert_array_equal(np.where(back.labels[j] >= 0, raw, 0), want[name])
        src = scene.frame_names.index(name)
        np.testing.assert_allclose(back.poses[j], scene.poses[src], atol=1e-9)
        np.testing.assert_array_equal(back.images[j], scene.images[src])
        np.testing.assert_allclose(back.depths[j], scene.depths[src], atol=5e-4)
    assert {back.class_names[c] for c in range(back.num_classes)} <= set(scene.class_names)  # names kept
    assert cli(["info", "--data", "replica", "--data-path", out]) == 0
    assert cli(["run", "--model", "hash_grid", "--preset", "tiny", "--data", "replica", "--data-path", out, "--superpixels", "20",
                "--rounds", "1", "--initial-fraction", "1.0", "--model-config.steps", "5", "--output", tmp_path / "again", "--no-progress"]) == 0


def test_scannet_and_nerfstudio_exports_load_back(small_run, tmp_path):
    want, _, scene = expected_labels(small_run, 1)
    out, _ = export_labels(small_run, fmt="scannet", out_dir=tmp_path / "sn", device="cpu", progress=False, fuse=False)
    back = load_scannet(out, width=64, height=48, train_stride=1, test_offset=None)
    for j, name in enumerate(back.frame_names):
        raw = np.where(back.labels[j] >= 0, np.asarray(back.class_ids)[np.clip(back.labels[j], 0, None)], 0)
        np.testing.assert_array_equal(raw, want[f"rgb_{name}"])
        np.testing.assert_allclose(back.intrinsics[j], scene.intrinsics[0], atol=1e-9)
    out, _ = export_labels(small_run, fmt="nerfstudio", out_dir=tmp_path / "ns", device="cpu", progress=False, fuse=False)
    back = load_nerfstudio(out / "transforms.json")
    assert sorted(back.frame_names) == sorted(want)
    for j, name in enumerate(back.frame_names):
        raw = np.where(back.labels[j] >= 0, np.asarray(back.class_ids)[np.clip(back.labels[j], 0, None)], 0)
        np.testing.assert_array_equal(raw, want[name])
        np.testing.assert_allclose(back.poses[j], scene.poses[scene.frame_names.index(name)], atol=1e-6)
    assert len(back.train_ids) == len(scene.train_ids)  # the split travels in train/test_filenames


def test_png_of_novel_views_and_the_map(small_run, tmp_path, monkeypatch):
    scene = source_scene(open_run(small_run).config)
    traj = tmp_path / "views.txt"
    np.savetxt(traj, scene.poses[scene.test_ids[:3]].reshape(3, 16))
    out, legend = export_labels(small_run, fmt="png", frames=str(traj), out_dir=tmp_path / "views", device="cpu", progress=False)
    names = sorted(p.name for p in (out / "labels").iterdir())
    assert names == ["view_0.png", "view_1.png", "view_2.png"]
    lab = read(out / "labels" / "view_0.png")
    assert lab.shape == (48, 64) and lab.max() < scene.num_classes
    # The map: the mesh holds vertices of every class that covers a fair share of the views.
    shares = np.bincount(np.concatenate([read(out / "labels" / n).ravel() for n in names]), minlength=scene.num_classes) / (3 * 64 * 48)
    present = {scene.class_names[c] for c in np.flatnonzero(shares > 0.03)}
    assert present and present <= set(legend["map"]["vertices_per_class"])
    mesh = o3d.t.io.read_triangle_mesh(str(out / "map" / "mesh.ply"))
    assert mesh.vertex.positions.shape[0] == legend["map"]["vertices"] > 0
    pcd = o3d.t.io.read_point_cloud(str(out / "map" / "points.ply"))
    ids = np.unique(pcd.point["class"].numpy())
    assert len(ids) and set(ids.tolist()) <= set(scene.class_ids)
    # `view --labels` opens the mesh; without a display it says how, with a command that reads it.
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    msg = view_labels(out)
    assert "No display" in msg and f"o3d.io.read_triangle_mesh({json.dumps(str(out / 'map' / 'mesh.ply'))})" in msg
    assert len(o3d.io.read_triangle_mesh(str(out / "map" / "mesh.ply")).vertex_colors) == legend["map"]["vertices"]


def test_a_person_run_keeps_the_persons_labels(tmp_path):
    from semal_plugin.tools.export_labels import Given

    regions = np.array([[[0, 0, 1], [2, 2, 1]]], np.int32)  # one 3x2 frame, three regions
    person = np.array([[[4, 4, NOT_LABELLED], [-1, -1, NOT_LABELLED]]], np.int16)
    region_map, given = Given(regions, np.array([True, False, True]), person, (6, 4)).frame(0)
    assert region_map.shape == given.shape == (4, 6)
    np.testing.assert_array_equal(given[:2], [[4, 4, 4, 4, NOT_LABELLED, NOT_LABELLED]] * 2)  # region 1 not pooled
    np.testing.assert_array_equal(given[2:], [[-1, -1, -1, -1, NOT_LABELLED, NOT_LABELLED]] * 2)  # void given stays void


def test_bench_export_counts_the_rays_it_renders(small_run):
    from semal_plugin.tools.bench import export

    res = export(small_run, 1, "test", False, "cpu")
    scene = source_scene(open_run(small_run).config)
    assert res["frames"] == len(scene.test_ids) and res["image_size"] == "64x48" and res["rays"] == len(scene.test_ids) * 64 * 48
    assert 0 < res["render_seconds"] <= res["seconds"] and res["fuse_seconds"] == 0  # no map asked for
    assert res["render_rays_per_s"] == pytest.approx(res["rays"] / res["render_seconds"])
    assert {"cpu", "cpu_capability", "amx", "threads", "precision"} <= set(res) and res["precision"] == "fp32"
