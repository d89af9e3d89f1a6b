"""Loaders round-trip tiny scenes written on the fly in each format, and reject bad files clearly."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from semal_plugin.errors import InputError
from scene_files import CX, CY, FL, H, TARGET, W, png, rgb_png, write_nerfstudio, write_replica, write_scannet
from semal_plugin.scene import VOID, load_nerfstudio, load_replica, load_scannet, load_scene

# ---------------------------------------------------------------------------------------------
# Replica
# ---------------------------------------------------------------------------------------------


def test_replica_round_trip(tmp_path: Path) -> None:
    data = write_replica(tmp_path / "room", names={0: "void", 3: "wall", 12: "lamp"})
    scene = load_replica(tmp_path / "room")
    # integer sort (a lexical sort would put 10, 11, 12 before 2) and the split of Semantic-NeRF's Replica loader (docs/architecture.md#data-layout)
    chosen = [0, 2, 5, 7, 10, 12]
    assert scene.frame_names == [f"rgb_{i}" for i in chosen]
    assert [chosen[k] for k in scene.train_ids] == [0, 5, 10]
    assert [chosen[k] for k in scene.test_ids] == [2, 7, 12]
    np.testing.assert_allclose(scene.poses, data["poses"][chosen], atol=1e-12)
    np.testing.assert_array_equal(scene.images, data["images"][chosen])
    np.testing.assert_allclose(scene.depths, data["depth_mm"][chosen] / 1000.0, rtol=1e-6)
    assert (scene.depths[data["depth_mm"][chosen] == 0] == 0).all()
    # hfov 90, continuous K: fx = fy = W/2, principal point at the image centre
    np.testing.assert_allclose(scene.intrinsics[0], [[W / 2, 0, W / 2], [0, W / 2, H / 2], [0, 0, 1]])
    # raw ids 3, 7, 12 -> 0, 1, 2 in ascending order; 0 -> void; 99 (unchosen frame only) absent
    assert scene.class_ids == [3, 7, 12]
    assert scene.class_names == ["wall", "class_7", "lamp"]
    raw = data["labels"][chosen]
    expected = np.select([raw == 3, raw == 7, raw == 12], [0, 1, 2], VOID)
    np.testing.assert_array_equal(scene.labels, expected)
    assert scene.labels.dtype == np.int16 and (scene.labels == VOID).any()
    assert (scene.near, scene.far) == (0.1, 10.0)


def test_replica_no_void_and_sequence_path(tmp_path: Path) -> None:
    write_replica(tmp_path / "room", n=6, ids=(4, 9))
    info = {"classes": [{"id": 4, "name": "chair"}, {"id": 9, "name": "sofa"}]}  # Replica's info_semantic.json
    (tmp_path / "room" / "info_semantic.json").write_text(json.dumps(info))
    scene = load_replica(tmp_path / "room" / "Sequence_1")  # the sequence folder itself
    assert scene.class_ids == [4, 9] and scene.class_names == ["chair", "sofa"]
    assert set(np.unique(scene.labels)) == {0, 1}  # no void pixel anywhere, nothing lost
    assert scene.name == "room"


def test_replica_custom_split(tmp_path: Path) -> None:
    write_replica(tmp_path / "room", n=10)
    scene = load_replica(tmp_path / "room", train_stride=3, test_offset=1)
    names = [scene.frame_names[k] for k in scene.train_ids], [scene.frame_names[k] for k in scene.test_ids]
    assert names == (["rgb_0", "rgb_3", "rgb_6", "rgb_9"], ["rgb_1", "rgb_4", "rgb_7"])
    scene = load_scene("replica", tmp_path / "room", test_offset=None)
    assert len(scene.test_ids) == 0 and scene.num_frames == 2
    half = load_replica(tmp_path / "room", width=W // 2, height=H // 2)
    assert half.image_size == (W // 2, H // 2) and half.depths.shape == (4, H // 2, W // 2)
    np.testing.assert_allclose(half.intrinsics[0], [[W / 4, 0, W / 4], [0, W / 4, H / 4], [0, 0, 1]])
    with pytest.raises(InputError, match="multiple of train_stride"):
        load_replica(tmp_path / "room", train_stride=2, test_offset=4)


def test_replica_missing_frame(tmp_path: Path) -> None:
    write_replica(tmp_path / "room")
    (tmp_path / "room" / "Sequence_1" / "semantic_class" / "semantic_class_3.png").unlink()
    with pytest.raises(InputError, match=r"semantic_class_3\.png"):
        load_replica(tmp_path / "room")


def test_replica_mismatched_size(tmp_path: Path) -> None:
    write_replica(tmp_path / "room")
    png(tmp_path / "room" / "Sequence_1" / "rgb" / "rgb_7.png", np.zeros((H + 2, W, 3), np.uint8))
    with pytest.raises(InputError, match=r"rgb_7\.png"):
        load_replica(tmp_path / "room")


def test_replica_non_finite_pose(tmp_path: Path) -> None:
    data = write_replica(tmp_path / "room")
    poses = data["poses"].reshape(13, 16).copy()
    poses[4, 3] = np.nan
    np.savetxt(tmp_path / "room" / "Sequence_1" / "traj_w_c.txt", poses)
    with pytest.raises(InputError, match=r"traj_w_c\.txt.*line 5"):
        load_replica(tmp_path / "room")


def test_replica_corruptpng(tmp_path: Path) -> None:
    write_replica(tmp_path / "room")
    (tmp_path / "room" / "Sequence_1" / "semantic_class" / "semantic_class_5.png").write_bytes(b"not a png \x00\x01" * 10)
    with pytest.raises(InputError, match=r"semantic_class_5\.png"):
        load_replica(tmp_path / "room")


def test_replica_missing_and_empty(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="nowhere"):
        load_replica(tmp_path / "nowhere")
    (tmp_path / "empty" / "Sequence_1" / "rgb").mkdir(parents=True)
    with pytest.raises(InputError, match="no rgb_"):
        load_replica(tmp_path / "empty")
    with pytest.raises(InputError, match="needs a path"):
        load_scene("replica", None)
    with pytest.raises(InputError, match="unknown dataset kind"):
        load_scene("kitti", tmp_path)


# ---------------------------------------------------------------------------------------------
# ScanNet
# ---------------------------------------------------------------------------------------------

SCANNET_TSV = "id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyu40class\n" + "\n".join(
    ["1\twall\twall\t1\t1\t12\twall", "2\tchair\tchair\t1\t5\t4\tchair", "5\tarmchair\tchair\t1\t5\t4\tchair",
     "7\tceiling lamp\tlamp\t1\t0\t0\tunannotated"]  # fmt: skip
)


def test_scannet_skip_inf_pose_and_resize(tmp_path: Path) -> None:
    data = write_scannet(tmp_path / "scene0000_00")
    with pytest.warns(UserWarning, match="skipped 1 frame"):
        scene = load_scannet(tmp_path / "scene0000_00", width=W, height=H)
    valid = [0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11]  # frame 3 has a -inf pose
    chosen = [valid[k] for k in (0, 2, 5, 7, 10)]
    assert scene.frame_names == [str(i) for i in chosen]
    assert [scene.frame_names[k] for k in scene.train_ids] == ["0", "6", "11"]
    assert [scene.frame_names[k] for k in scene.test_ids] == ["2", "8"]
    np.testing.assert_allclose(scene.poses, data["poses"][chosen])
    assert scene.image_size == (W, H)
    np.testing.assert_allclose(scene.images[:, 0, 0, 0], [10 * i + 5 for i in chosen], atol=2)  # JPEG
    np.testing.assert_allclose(scene.depths[:, 3, 3], [(1000 + i) / 1000 for i in chosen], rtol=1e-6)
    # integer-centred K -> continuous (+0.5), then halved with the image
    np.testing.assert_allclose(scene.intrinsics[0], [[10.0, 0, 8.0], [0, 10.5, 6.0], [0, 0, 1]])
    assert scene.class_ids == [1, 2, 5, 7]  # no label map: raw ScanNet ids
    raw = data["blocks"][chosen]
    np.testing.assert_array_equal(scene.labels, np.select([raw == 1, raw == 2, raw == 5, raw == 7], [0, 1, 2, 3], VOID))


def test_scannet_nyu40_mapping(tmp_path: Path) -> None:
    data = write_scannet(tmp_path / "scans" / "scene0000_00")
    (tmp_path / "scans" / "scannetv2-labels.combined.tsv").write_text(SCANNET_TSV)  # found beside the scene
    with pytest.warns(UserWarning):
        scene = load_scene("scannet", tmp_path / "scans" / "scene0000_00", width=W, height=H)
    assert scene.class_ids == [1, 5] and scene.class_names == ["wall", "chair"]
    raw = data["blocks"][[0, 2, 6, 8, 11]]
    # ScanNet chair (2) and armchair (5) are both NYU40 chair; ceiling lamp maps to 0 = void
    np.testing.assert_array_equal(scene.labels, np.select([raw == 1, (raw == 2) | (raw == 5)], [0, 1], VOID))
    with pytest.raises(InputError, match="missing.tsv"):
        load_scannet(tmp_path / "scans" / "scene0000_00", label_map=tmp_path / "missing.tsv")


def test_scannet_bad_files(tmp_path: Path) -> None:
    root = tmp_path / "scene"
    write_scannet(root)
    (root / "label-filt" / "4.png").unlink()
    with pytest.raises(InputError, match=r"4\.png"):
        load_scannet(root)
    png(root / "label-filt" / "4.png", np.zeros((2 * H, 2 * W), np.uint16))
    (root / "color" / "0.jpg").write_bytes(b"\xff\xd8garbage")
    with pytest.raises(InputError, match=r"0\.jpg"), pytest.warns(UserWarning):
        load_scannet(root)


# ---------------------------------------------------------------------------------------------
# nerfstudio
# ---------------------------------------------------------------------------------------------


def test_nerfstudio_opengl_to_opencv(tmp_path: Path) -> None:
    data = write_nerfstudio(tmp_path / "ns", n=10)
    scene = load_nerfstudio(tmp_path / "ns")
    chosen = [0, 2, 5, 7]  # frames sorted by name with integers numerically: frame_1 .. frame_10
    assert scene.frame_names == [f"frame_{i + 1}" for i in chosen]
    assert scene.class_ids == [2, 3] and scene.class_names == ["marker", "table"]
    for j, i in enumerate(chosen):
        w2c = np.linalg.inv(scene.poses[j])
        K = scene.intrinsics[j]
        p = (w2c @ np.append(TARGET, 1.0))[:3]
        assert p[2] > 1.0 and np.linalg.norm(p[:2]) < 1e-9  # OpenCV +z looks straight at the target
        uv = K @ p / p[2]
        np.testing.assert_allclose(uv[:2], [CX, CY], atol=1e-9)  # ... which projects to the centre
        m = (w2c @ np.append(data["marker"], 1.0))[:3]
        u, v = np.floor((K @ m / m[2])[:2]).astype(int)
        assert (u, v) == data["marks"][i]  # the marker lands where the label says it is
        assert scene.labels[j, v, u] == 0 and (scene.labels[j] == 1).sum() == W * H - 1
    np.testing.assert_allclose(scene.depths[:, 0, 0], [(1500 + i) / 1000 for i in chosen], rtol=1e-6)
    assert scene.far == pytest.approx(1.25 * 1.507) and scene.near == pytest.approx(scene.far / 100)


def test_nerfstudio_split_keys_and_working_size(tmp_path: Path) -> None:
    write_nerfstudio(tmp_path / "ns", split=True)
    scene = load_nerfstudio(tmp_path / "ns" / "transforms.json", width=W // 2, height=H // 2)
    assert [scene.frame_names[k] for k in scene.train_ids] == ["frame_2", "frame_4"]
    assert [scene.frame_names[k] for k in scene.test_ids] == ["frame_7"]
    assert scene.image_size == (W // 2, H // 2)
    np.testing.assert_allclose(scene.intrinsics[0], [[FL / 2, 0, CX / 2], [0, FL / 2, CY / 2], [0, 0, 1]])


def test_nerfstudio_undistorts_opencv(tmp_path: Path) -> None:
    """A point drawn at its distorted position ends up at its pinhole projection after loading."""
    root = tmp_path / "ns"
    w, h, f, k1 = 64, 48, 40.0, -0.3
    K_int = np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]])
    X = np.array([[0.6, -0.4, 1.0]])
    (uv,), _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K_int, np.array([k1, 0, 0, 0, 0.0]))
    sem = np.ones((h, w), np.uint8)
    cv2.circle(sem, (int(round(uv[0][0])), int(round(uv[0][1]))), 2, 5, -1)
    png(root / "semantics" / "a.png", sem)
    rgb_png(root / "images" / "a.png", np.zeros((h, w, 3), np.uint8))
    meta = {"fl_x": f, "fl_y": f, "cx": w / 2, "cy": h / 2, "w": w, "h": h, "k1": k1, "k2": 0, "p1": 0, "p2": 0,
            "frames": [{"file_path": "images/a.png", "transform_matrix": np.eye(4).tolist()}]}  # fmt: skip
    (root / "transforms.json").write_text(json.dumps(meta))
    scene = load_nerfstudio(root)
    pinhole = K_int @ X[0] / X[0, 2]  # integer-centred pixel coordinates
    vs, us = np.nonzero(scene.labels[0] == scene.class_ids.index(5))
    assert abs(us.mean() - pinhole[0]) < 1.5 and abs(vs.mean() - pinhole[1]) < 1.5
    assert abs(uv[0][0] - pinhole[0]) > 3.5  # without undistortion it would be this far off
    assert scene.depths is None


def test_nerfstudio_bad_files(tmp_path: Path) -> None:
    root = tmp_path / "ns"
    write_nerfstudio(root)
    (root / "semantics" / "frame_3.png").unlink()  # frame_3 is a test frame using the fallback
    with pytest.raises(InputError, match=r"semantics/frame_3\.png"):
        load_nerfstudio(root)
    png(root / "semantics" / "frame_3.png", np.zeros((H, W + 1), np.uint8))
    with pytest.raises(InputError, match=r"frame_3\.png.*differs"):
        load_nerfstudio(root)
    write_nerfstudio(root, extra={"frames": [{"file_path": "images/frame_1.png", "transform_matrix": [[np.inf] * 4] * 4}]})
    with pytest.raises(InputError, match=r"transforms\.json"):
        load_nerfstudio(root)
    (root / "transforms.json").write_text("{ not json")
    with pytest.raises(InputError, match=r"transforms\.json"):
        load_nerfstudio(root)


# ---------------------------------------------------------------------------------------------
# Without depth (run --no-depth): every loader gives the scene an RGB-only capture of it would
# ---------------------------------------------------------------------------------------------


def _same_but_depth(a, b) -> None:
    assert a.depths is not None and b.depths is None
    assert a.frame_names == b.frame_names and a.class_ids == b.class_ids
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.poses, b.poses)


def test_no_depth_reads_no_depth_file(tmp_path: Path) -> None:
    write_replica(tmp_path / "rep")
    with_depth = load_scene("replica", tmp_path / "rep")
    (tmp_path / "rep" / "Sequence_1" / "depth" / "depth_2.png").write_bytes(b"not a png")  # never opened without depth
    (tmp_path / "rep" / "Sequence_1" / "depth" / "depth_40.png").write_bytes(b"")  # nor checked against the rgb frames
    _same_but_depth(with_depth, load_scene("replica", tmp_path / "rep", depth=False))
    with pytest.raises(InputError, match="depth_40.png has no rgb frame"):
        load_scene("replica", tmp_path / "rep")

    write_scannet(tmp_path / "sn")
    a, b = load_scannet(tmp_path / "sn", width=W, height=H), load_scene("scannet", tmp_path / "sn", width=W, height=H, depth=False)
    _same_but_depth(a, b)

    write_nerfstudio(tmp_path / "ns")
    a, b = load_nerfstudio(tmp_path / "ns"), load_scene("nerfstudio", tmp_path / "ns", depth=False)
    _same_but_depth(a, b)
    assert a.far == pytest.approx(1.25 * a.depths.max()) and b.far == 10.0  # far comes from depth only where there is depth


def test_no_depth_on_the_built_in_room(tiny_scene_dir: Path) -> None:
    _same_but_depth(load_scene("synthetic", tiny_scene_dir), load_scene("synthetic", tiny_scene_dir, depth=False))
