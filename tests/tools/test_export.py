import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import torch

from semal_plugin.errors import InputError
from semal_plugin.tools.export import (
    CAMERA_RGB,
    HIGHLIGHT,
    camera_frusta,
    check_export_dir,
    class_palette,
    entropy_colours,
    export_selection,
    resolve_round,
    selection_overlays,
    write_export,
)
from semal_plugin.tools.viewer import view_run
from semal_plugin.field import FieldModel, RenderOutput, TrainStats
from semal_plugin.scene import Scene

TOL = 1 / 255 + 1e-9


def tiny_map():
    # 4x6 frame with three regions (global ids 10, 11, 12).
    return np.array(
        [[10, 10, 11, 11, 12, 12],
         [10, 10, 11, 11, 12, 12],
         [10, 10, 10, 11, 12, 12],
         [10, 10, 10, 11, 11, 12]], dtype=np.int32)


def test_overlay_and_mask_on_hand_made_regions():
    rm = tiny_map()
    image = np.full((4, 6, 3), 100, np.uint8)
    entropy = np.zeros((4, 6))
    overlay, mask, ent = selection_overlays(image, rm, np.array([11]), entropy, num_classes=5)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) == {0, 255}
    np.testing.assert_array_equal(mask == 255, rm == 11)
    # Unselected pixels are untouched; selected ones are tinted or outlined with the highlight.
    np.testing.assert_array_equal(overlay[rm != 11], image[rm != 11])
    sel = overlay[rm == 11]
    tinted = (np.array([100, 100, 100]) + HIGHLIGHT) // 2
    assert all((p == tinted).all() or (p == HIGHLIGHT).all() for p in sel)
    # (0, 2) touches region 10 on its left: a boundary pixel.
    np.testing.assert_array_equal(overlay[0, 2], HIGHLIGHT)
    assert ent.shape == (4, 6, 3) and ent.dtype == np.uint8
    # Selecting two regions: the mask is exactly their union.
    _, mask2, _ = selection_overlays(image, rm, np.array([10, 12, 99]), entropy, num_classes=5)
    np.testing.assert_array_equal(mask2 == 255, np.isin(rm, [10, 12]))


def test_entropy_normalised_by_log_c():
    c = 7
    uniform = np.full((2, 2), math.log(c))
    np.testing.assert_array_equal(entropy_colours(uniform, c), entropy_colours(np.full((2, 2), 50.0), c))
    assert not np.array_equal(entropy_colours(uniform / 2, c), entropy_colours(uniform, c))
    # The same entropy looks the same in any frame: no per-image stretching.
    a = entropy_colours(np.array([[0.3, 0.3]]), c)
    b = entropy_colours(np.array([[0.3, 1.9]]), c)
    np.testing.assert_array_equal(a[0, 0], b[0, 0])


def test_palette_deterministic_and_distinct():
    for c in (3, 20, 45):
        p = class_palette(c)
        assert p.shape == (c, 3) and p.dtype == np.uint8
        np.testing.assert_array_equal(p, class_palette(c))
        assert len({tuple(x) for x in p}) == c
        assert np.abs(p.astype(int) - HIGHLIGHT).sum(1).min() > 60  # nothing mistaken for a selection


def test_point_cloud_and_frusta_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    n, c = 500, 6
    points = rng.normal(size=(n, 3))
    pred = rng.integers(0, c, n)
    selected = rng.random(n) < 0.2
    poses = np.repeat(np.eye(4)[None], 3, 0)
    poses[:, 0, 3] = [0.0, 1.0, 2.0]
    K = np.array([[10.0, 0, 4], [0, 10, 3], [0, 0, 1]])
    names = [f"c{i}" for i in range(c)]
    frames = [{"name": "rgb_5", "image": np.zeros((4, 6, 3), np.uint8), "region_map": tiny_map(),
               "entropy": np.zeros((4, 6))}]
    out = write_export(tmp_path, frames, np.array([11]), points, pred, selected, poses, K, 8, 6,
                       class_names=names, camera_highlight=np.array([False, True, False]), frustum_scale=0.5)

    pcd = o3d.io.read_point_cloud(str(out["points"]))
    assert len(pcd.points) == n
    np.testing.assert_allclose(np.asarray(pcd.points), points, atol=1e-6)
    colours = np.asarray(pcd.colors)
    palette = class_palette(c) / 255.0
    np.testing.assert_allclose(colours[selected], np.broadcast_to(HIGHLIGHT / 255.0, (selected.sum(), 3)), atol=TOL)
    np.testing.assert_allclose(colours[~selected], palette[pred[~selected]], atol=TOL)

    ls = o3d.io.read_line_set(str(out["cameras"]))
    assert len(ls.lines) == 8 * 3 and len(ls.points) == 5 * 3
    pts = np.asarray(ls.points)
    np.testing.assert_allclose(pts[5], [1.0, 0.0, 0.0])  # camera 1's apex is its centre
    # Rim corner (0, 0) of camera 1 at depth 0.5: ((0 - 4) / 10, (0 - 3) / 10, 1) * 0.5 + centre.
    np.testing.assert_allclose(pts[6], [1.0 - 0.2, -0.15, 0.5], atol=1e-6)
    lc = np.asarray(ls.colors)
    np.testing.assert_allclose(lc[8:16], np.broadcast_to(HIGHLIGHT / 255.0, (8, 3)), atol=TOL)
    np.testing.assert_allclose(lc[:8], np.broadcast_to(CAMERA_RGB / 255.0, (8, 3)), atol=TOL)

    legend = json.loads(out["legend"].read_text())
    assert [e["rgb"] for e in legend["classes"]] == class_palette(c).tolist()
    fr = out["frames"]["rgb_5"]
    mask = cv2.imread(str(fr["mask"]), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(mask == 255, tiny_map() == 11)
    overlay = cv2.imread(str(fr["overlay"]))[..., ::-1]
    np.testing.assert_array_equal(overlay[0, 2], HIGHLIGHT)
    assert not list(tmp_path.rglob("*.tmp*"))  # atomic writes leave no temporaries


def test_frusta_geometry_rotated_camera():
    # A camera looking along world +x (OpenCV: z forward): the rim lies at x = scale.
    R = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)  # camera z -> world x
    pose = np.eye(4)
    pose[:3, :3] = R
    K = np.array([[2.0, 0, 2], [0, 2, 2], [0, 0, 1]])
    ls = camera_frusta(pose[None], K[None], 4, 4, 3.0, np.array([False]))
    pts = np.asarray(ls.points)
    np.testing.assert_allclose(pts[1:, 0], 3.0)
    np.testing.assert_allclose(np.abs(pts[1:, 1:]), 3.0)  # half-extent (W/2)/fx * scale


class PlaneField(FieldModel):
    """A real, analytic field: the plane z = 2, class 1 where x > 0, sure about it away from x = 0."""

    name = "plane"

    def __init__(self):
        self._device = torch.device("cpu")

    @classmethod
    def create(cls, scene, config, device, seed):
        return cls()

    def fit(self, scene, labels, progress=True):
        return TrainStats(0, 0.0, 0.0, 0.0, 0.0)

    def render_rays(self, origins, directions):
        t = (2.0 - origins[:, 2]) / directions[:, 2]
        x = origins[:, 0] + t * directions[:, 0]
        logits = torch.stack([-4 * x, 4 * x, torch.zeros_like(x)], -1)
        return RenderOutput(logits=logits, depth=t)

    def save(self, path):
        torch.save({}, path)

    @classmethod
    def load(cls, path, device):
        return cls()

    @property
    def device(self):
        return self._device


def plane_scene(n=3, w=8, h=6):
    poses = np.repeat(np.eye(4)[None], n, 0)
    poses[:, 0, 3] = np.linspace(-0.5, 0.5, n)
    K = np.repeat(np.array([[[4.0, 0, w / 2], [0, 4, h / 2], [0, 0, 1]]]), n, 0)
    return Scene("plane", np.full((n, h, w, 3), 90, np.uint8), poses, K, np.zeros((n, h, w), np.int16),
                 ["left", "right", "none"], [1, 2, 3], np.arange(n), np.array([], int),
                 frame_names=[f"rgb_{5 * i}" for i in range(n)])


def test_export_selection_back_projects_rendered_depth(tmp_path):
    scene = plane_scene()
    # Two regions per frame: left and right halves; ids contiguous per frame.
    maps = np.stack([np.where(np.arange(8)[None, :] < 4, 2 * i, 2 * i + 1).repeat(6, 0) for i in range(3)])
    selected = np.array([3])  # right half of frame 1
    out = export_selection(scene, maps, selected, PlaneField(), tmp_path, progress=False)
    assert set(out["frames"]) == {"rgb_5"}  # only the frame with a selection gets pictures
    pcd = o3d.io.read_point_cloud(str(out["points"]))
    pts, col = np.asarray(pcd.points), np.asarray(pcd.colors)
    assert len(pts) == 3 * 8 * 6
    np.testing.assert_allclose(pts[:, 2], 2.0, atol=1e-5)  # on the plane: o + D(r) d
    # Frame 0, pixel (u=0, v=0): x = -0.5 + (0.5 - 4) / 4 * 2.
    np.testing.assert_allclose(pts[0, :2], [-0.5 - 1.75, (0.5 - 3) / 4 * 2], atol=1e-5)
    palette = class_palette(3) / 255.0
    sel = np.zeros(len(pts), bool)
    sel[48:96] = (maps[1].ravel() == 3)
    np.testing.assert_allclose(col[sel], np.broadcast_to(HIGHLIGHT / 255.0, (sel.sum(), 3)), atol=TOL)
    expect = palette[(pts[~sel, 0] > 0).astype(int)]
    np.testing.assert_allclose(col[~sel], expect, atol=TOL)
    ls = o3d.io.read_line_set(str(out["cameras"]))
    hl = np.all(np.abs(np.asarray(ls.colors) - HIGHLIGHT / 255.0) < TOL, 1)
    np.testing.assert_array_equal(hl, np.repeat([False, True, False], 8))
    ent = cv2.imread(str(out["frames"]["rgb_5"]["entropy"]))[..., ::-1]
    assert ent.shape == (6, 8, 3)
    # Subsampling: a cap of 40 points takes every 2nd pixel in u and v (3 * 4 * 3 = 36 points).
    out2 = export_selection(scene, maps, selected, PlaneField(), tmp_path / "sub", max_points=40, progress=False)
    assert len(o3d.io.read_point_cloud(str(out2["points"])).points) == 36
    assert json.loads(out2["legend"].read_text())["pixel_stride"] == 2


def make_run_with_export(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    for k in (0, 1):
        (run / "rounds" / str(k)).mkdir(parents=True)
        np.save(run / "rounds" / str(k) / "selected.npy", np.array([1, 2], np.int64))
    (run / "rounds" / "2").mkdir()  # the last round selects nothing
    (run / "config.json").write_text("{}")  # a run directory is one with a config.json
    export_selection(plane_scene(), np.stack([np.zeros((6, 8), int), np.ones((6, 8), int), np.full((6, 8), 2)]),
                     np.array([1]), PlaneField(), run / "export" / "round1", progress=False)
    return run


def test_rounds_resolution(tmp_path):
    run = make_run_with_export(tmp_path)
    assert resolve_round(run, None) == 1
    assert resolve_round(run, 0) == 0
    with pytest.raises(InputError, match="selected.npy"):
        resolve_round(run, 2)
    (tmp_path / "fresh").mkdir()
    (tmp_path / "fresh" / "config.json").write_text("{}")
    with pytest.raises(InputError, match="selected nothing"):
        resolve_round(tmp_path / "fresh", None)
    with pytest.raises(InputError, match="not a run directory"):
        resolve_round(tmp_path / "empty", None)


def test_an_export_folder_is_new_empty_or_an_earlier_export_of_the_same_round(tmp_path):
    """check_export_dir: the export writes only where it wrote before (legend.json's run and round,
    the run's path however it is spelt), never over a user's files or another round's export."""
    run = make_run_with_export(tmp_path)
    earlier = tmp_path / "earlier"
    export_selection(plane_scene(), np.stack([np.zeros((6, 8), int), np.ones((6, 8), int), np.full((6, 8), 2)]),
                     np.array([1]), PlaneField(), earlier, progress=False, meta={"run": str(run), "round": 1})
    check_export_dir(tmp_path / "new", run, 1)
    (tmp_path / "empty").mkdir()
    check_export_dir(tmp_path / "empty", run, 1)
    check_export_dir(earlier, run, 1)
    check_export_dir(earlier, tmp_path / "." / "run", 1)
    with pytest.raises(InputError, match="not an export of round 0 of this run"):
        check_export_dir(earlier, run, 0)
    with pytest.raises(InputError, match="not an export of round 1 of this run"):
        check_export_dir(earlier, tmp_path / "other", 1)
    with pytest.raises(InputError, match="not an export of round 1 of this run"):
        check_export_dir(run / "export" / "round1", run, 1)  # legend.json without run and round
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_export_dir(run / "config.json", run, 1)
    legend = json.loads((earlier / "legend.json").read_text())
    assert (legend["run"], legend["round"]) == (str(run), 1)
    shutil.rmtree(earlier / "frames")
    (earlier / "frames").write_text("x")
    with pytest.raises(InputError, match="is a file where the export writes a folder"):
        check_export_dir(earlier, run, 1)


def test_view_without_display_gives_instructions(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    run = make_run_with_export(tmp_path)
    msg = view_run(run)
    points = run / "export" / "round1" / "points.ply"
    assert "No display" in msg and str(points) in msg and str(run / "export" / "round1" / "cameras.ply") in msg
    assert "o3d.io.read_point_cloud" in msg
