"""The extension API (semal_plugin.__all__): the helpers an outside author needs are exported and
behave as docs/extending.md#the-fieldmodel-contract says."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

import semal_plugin
from semal_plugin import ExportsOnnx, FieldModel, Scene, TrainsInSteps, frame_rays, pixel_rays, require, unlabelled_budget
from semal_plugin.field import get_adapter
from semal_plugin.scene import load_scene
from semal_plugin.testing import synthetic_pool


def test_the_helpers_are_exported():
    assert {"pixel_rays", "frame_rays", "require", "unlabelled_budget", "TrainsInSteps", "ExportsOnnx"} <= set(semal_plugin.__all__)
    for name in semal_plugin.__all__:
        assert getattr(semal_plugin, name) is not None
    assert semal_plugin.__doc__ and all(n in semal_plugin.__doc__ for n in ("pixel_rays", "unlabelled_budget", "Scene.bounds()"))


def test_scene_bounds_is_the_box_a_volumetric_field_is_built_in(tiny_scene_dir):
    scene = load_scene("replica", tiny_scene_dir)
    box = scene.bounds()
    assert box.shape == (2, 3) and box.dtype == np.float32 and (box[1] > box[0]).all()
    for model in ("semantic_nerf", "hash_grid"):
        field = get_adapter(model).create(scene, get_adapter(model).preset("tiny"), torch.device("cpu"), 0)
        assert np.array_equal(field.bounds.numpy(), box), model
    # every back-projected sensor-depth point of the training frames lies in it
    points = scene.points()
    assert ((points >= box[0]) & (points <= box[1])).all() and np.array_equal(np.stack([points.min(0), points.max(0)]), box)
    # without depth: the training frames' view frusta cut at `far`, which hold every camera and the box seen
    frusta = dataclasses.replace(scene, depths=None).bounds()
    assert (frusta[0] <= box[0]).all() and (frusta[1] >= box[1]).all()
    assert (frusta[0] <= scene.poses[scene.train_ids, :3, 3]).all() and (frusta[1] >= scene.poses[scene.train_ids, :3, 3]).all()


def test_rays_have_unit_camera_z_so_t_is_z_depth(tiny_scene_dir):
    scene: Scene = load_scene("replica", tiny_scene_dir)
    f = int(scene.train_ids[0])
    K, c2w = scene.intrinsics[f], scene.poses[f]
    w, h = scene.image_size
    o, d = frame_rays(K, c2w, w, h)
    assert o.shape == d.shape == (w * h, 3) and o.dtype == d.dtype == np.float32
    cam = d @ c2w[:3, :3]  # world -> camera rotation (c2w's rotation is orthonormal)
    np.testing.assert_allclose(cam[:, 2], 1.0, atol=1e-5)
    # the sensor depth along such a ray lands on the point that projects back onto its pixel centre
    u, v = np.array([3, w - 2]), np.array([5, h - 1])
    o2, d2 = pixel_rays(K, c2w, u, v)
    np.testing.assert_array_equal(d2, d.reshape(h, w, 3)[v, u])
    z = scene.depths[f][v, u]
    p_cam = (np.linalg.inv(c2w) @ np.c_[o2 + z[:, None] * d2, np.ones(2)].T)[:3].T
    np.testing.assert_allclose(p_cam[:, 2], z, rtol=1e-5)
    px = (K @ (p_cam / p_cam[:, 2:]).T).T[:, :2]
    np.testing.assert_allclose(px, np.c_[u + 0.5, v + 0.5], atol=1e-3)


def test_optional_capabilities_are_protocols():
    semantic, onnx = get_adapter("semantic_nerf"), get_adapter("onnx")
    assert issubclass(semantic, TrainsInSteps) and issubclass(semantic, ExportsOnnx)
    assert not issubclass(onnx, TrainsInSteps) and not issubclass(onnx, ExportsOnnx)
    assert not issubclass(FieldModel, TrainsInSteps)


def test_strategy_helpers():
    pool = synthetic_pool(50, np.random.default_rng(0), labelled_fraction=0.4)
    ids, k = unlabelled_budget(pool, 1000)
    assert ids.tolist() == np.flatnonzero(~pool.labelled).tolist() and k == len(ids)
    assert unlabelled_budget(pool, -2)[1] == 0
    assert require(pool, "features", "s", width=0).shape == (50, 6)
    pool.entropy = None
    try:
        require(pool, "entropy", "my_strategy")
    except ValueError as e:
        assert "my_strategy" in str(e) and "entropy" in str(e)
    else:
        raise AssertionError("require did not refuse a missing field")
