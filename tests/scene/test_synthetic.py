"""The built-in synthetic room: deterministic, geometrically exact depth, many (rare) classes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from semal_plugin.errors import InputError
from semal_plugin.geometry.rays import frame_rays
from semal_plugin.scene import load_replica, load_scene
from semal_plugin.scene.synthetic import CLASSES, build_room, generate_synthetic, synthetic_scene

SIZE = dict(width=48, height=36, num_frames=20)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("synthetic")
    return {name: generate_synthetic(root / name, seed=seed, **SIZE) for name, seed in (("a", 0), ("b", 0), ("c", 1))}


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_layout_and_no_partial_leftovers(scenes: dict[str, Path]) -> None:
    seq = scenes["a"] / "Sequence_1"
    for sub, prefix in (("rgb", "rgb"), ("depth", "depth"), ("semantic_class", "semantic_class")):
        assert sorted(p.name for p in (seq / sub).glob(f"{prefix}_*.png")) == sorted(f"{prefix}_{i}.png" for i in range(20))
    assert len(list((seq / "semantic_class").glob("vis_sem_class_*.png"))) == 20
    assert np.loadtxt(seq / "traj_w_c.txt").shape == (20, 16)
    assert (scenes["a"] / "classes.json").is_file()
    assert not [p for p in scenes["a"].parent.iterdir() if p.name.startswith(".")]  # temp dirs were renamed


def test_deterministic_per_seed(scenes: dict[str, Path]) -> None:
    a, b, c = (_files(scenes[k]) for k in "abc")
    assert a == b  # byte-identical PNGs and poses for the same seed
    assert a.keys() == c.keys()
    differ = [k for k in a if a[k] != c[k]]
    assert "Sequence_1/traj_w_c.txt" in differ and len(differ) > 60  # another seed, another room


def test_depth_lies_on_the_geometry(scenes: dict[str, Path]) -> None:
    scene = load_replica(scenes["a"])
    raycast = build_room(0).raycasting_scene()
    w, h = scene.image_size
    for k in range(scene.num_frames):
        o, d = frame_rays(scene.intrinsics[k], scene.poses[k], w, h)
        z = scene.depths[k].ravel()
        assert (z > scene.near).all() and (z < scene.far).all()  # closed room, cameras in free space
        points = (o + z[:, None] * d).astype(np.float32)
        dist = raycast.compute_distance(o3d.core.Tensor(points)).numpy()
        assert dist.max() < 2e-3  # mm quantisation only
    # the labels say what the ray hits: the centre pixel's geometry carries the same class
    o, d = frame_rays(scene.intrinsics[0], scene.poses[0], w, h)
    hit = raycast.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1)))
    raw = build_room(0).raw_ids[hit["geometry_ids"].numpy().astype(np.int64)].reshape(h, w)
    expected = np.full((h, w), -1)
    for c, rid in enumerate(scene.class_ids):
        expected[raw == rid] = c
    assert (scene.labels[0] != expected).mean() < 0.01  # float rounding may flip a ray at an exact edge


def test_many_and_rare_classes(scenes: dict[str, Path]) -> None:
    scene = load_scene("synthetic", scenes["a"])
    assert scene.class_ids == sorted(scene.class_ids) and 0 not in scene.class_ids
    assert scene.num_classes >= 22
    assert np.diff(scene.class_ids).max() > 1  # sparse raw ids were remapped to 0..C-1
    assert set(np.unique(scene.labels)) == set(range(-1, scene.num_classes))
    assert [CLASSES[i] for i in scene.class_ids] == scene.class_names
    shares = scene.class_pixel_shares()
    assert (shares < 0.005).sum() >= 8  # many rare small-object classes
    void = (scene.labels < 0).mean()
    assert 0 < void < 0.05  # a few unlabelled pixels
    train_present = scene.class_pixel_shares(scene.train_ids) > 0
    assert train_present.sum() >= scene.num_classes - 3
    assert len(scene.train_ids) == 4 and len(scene.test_ids) == 4


def test_cache_generates_once(tmp_path: Path, scenes: dict[str, Path]) -> None:
    first = synthetic_scene(seed=0, cache_dir=tmp_path, **SIZE)
    (folder,) = tmp_path.iterdir()
    stamp = (folder / "Sequence_1" / "traj_w_c.txt").stat().st_mtime_ns
    second = load_scene("synthetic", None, seed=0, cache_dir=tmp_path, **SIZE)
    assert (folder / "Sequence_1" / "traj_w_c.txt").stat().st_mtime_ns == stamp
    reference = load_replica(scenes["a"])
    for s in (first, second):
        np.testing.assert_array_equal(s.images, reference.images)
        np.testing.assert_array_equal(s.labels, reference.labels)
    assert first.name == "synthetic-room-seed0"


def test_generate_refuses_non_empty_dir(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        generate_synthetic(tmp_path / "x", seed=0, width=8, height=6, num_frames=2)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


def test_load_scene_generates_into_a_new_path(tmp_path: Path) -> None:
    scene = load_scene("synthetic", tmp_path / "mine", seed=3, width=16, height=12, num_frames=8)
    assert (tmp_path / "mine" / "Sequence_1" / "rgb" / "rgb_7.png").is_file()
    assert scene.image_size == (16, 12) and scene.frame_names == ["rgb_0", "rgb_2", "rgb_5", "rgb_7"]


def test_void_room_unlabels_surfaces_and_cuts_depth_holes(scenes: dict[str, Path], tmp_path: Path) -> None:
    from semal_plugin.scene.synthetic.files import HOLES, UNANNOTATED
    from semal_plugin.scene.synthetic.room import RAW_ID

    void = generate_synthetic(tmp_path / "void", seed=0, void=True, **SIZE)

    def frames(folder: Path, sub: str, prefix: str) -> np.ndarray:
        return np.stack([cv2.imread(str(folder / "Sequence_1" / sub / f"{prefix}_{i}.png"), cv2.IMREAD_UNCHANGED) for i in range(SIZE["num_frames"])])

    for sub, prefix in (("rgb", "rgb"),):  # same colour; traj_w_c.txt the same cameras
        assert np.array_equal(frames(scenes["a"], sub, prefix), frames(void, sub, prefix))
    assert (scenes["a"] / "Sequence_1" / "traj_w_c.txt").read_bytes() == (void / "Sequence_1" / "traj_w_c.txt").read_bytes()
    raw = {name: frames(f, "semantic_class", "semantic_class") for name, f in (("plain", scenes["a"]), ("void", void))}
    depth = {name: frames(f, "depth", "depth") for name, f in (("plain", scenes["a"]), ("void", void))}
    gone = np.isin(raw["plain"], [RAW_ID[n] for n in UNANNOTATED + HOLES])
    assert gone.any() and (raw["void"][gone] == 0).all()  # every unannotated or hole pixel is void
    assert np.array_equal(raw["void"][~gone], raw["plain"][~gone])  # and nothing else changed
    holes = np.isin(raw["plain"], [RAW_ID[n] for n in HOLES])
    assert holes.any() and (depth["void"][holes] == 0).all() and np.array_equal(depth["void"][~holes], depth["plain"][~holes])
    plain, holed = load_replica(scenes["a"]), load_replica(void)
    names = set(holed.class_names)
    assert not names & set(UNANNOTATED + HOLES) and len(holed.class_names) < len(plain.class_names)
    assert 0.1 < float((holed.labels < 0).mean()) < 0.4  # a real capture's share of void (Replica: ~22%)
