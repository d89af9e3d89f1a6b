"""The adapter contract (semal_plugin.FieldModel), checked on every installed adapter.

Parametrised over the entry-point group `semal_plugin.adapters`, so a third-party adapter on the
path is checked too (tests/test_plugins.py runs this file against an installed plugin). Trainable
adapters: presets, seeded creation, render shapes, checkpoints, and labels that spread to unlabelled
pixels. Non-trainable ones (`onnx`): create/fit refuse, and a field exported by a trainable adapter
loads and renders.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from extras import extra

from semal_plugin.errors import InputError
from semal_plugin.field import FieldConfig, FieldModel, get_adapter
from semal_plugin.geometry.rays import pixel_rays
from semal_plugin.loop.metrics import compute_metrics
from semal_plugin.plugins import ADAPTER_GROUP, available
from semal_plugin.scene import load_scene

CPU = torch.device("cpu")
NAMES = sorted(available(ADAPTER_GROUP))
# Built-in adapters of an optional extra: adapter -> (extra, module it needs). Their tests skip
# without the extra and fail where scripts/setup.sh installed it (tests/extras.py).
NEEDS_EXTRA = {"nerfstudio": ("nerfstudio", "nerfstudio")}


@pytest.fixture(autouse=True)
def _adapter_extra(request):
    params = getattr(request.node, "callspec", None)
    name = params.params.get("name") if params else None
    if name in NEEDS_EXTRA:
        extra(*NEEDS_EXTRA[name])


def _trainable(name: str) -> bool | None:
    """None when the adapter does not even load (test_every_adapter_loads says why)."""
    try:
        return bool(get_adapter(name).trainable)
    except InputError:
        return None


TRAINABLE = [n for n in NAMES if _trainable(n)]
RENDER_ONLY = [n for n in NAMES if _trainable(n) is False]
# Trainable adapters that can export ONNX for a render-only adapter to load.
EXPORTERS = [n for n in TRAINABLE if callable(getattr(get_adapter(n), "export_onnx", None))]


def small_config(cls: type[FieldModel], steps: int | None = None) -> FieldConfig:
    """The adapter's test-sized config: its "tiny" preset, else its first; `steps` replaced if it has them."""
    cfg = cls.presets["tiny"] if "tiny" in cls.presets else next(iter(cls.presets.values()))
    if steps is not None and "steps" in {f.name for f in dataclasses.fields(cfg)}:
        cfg = dataclasses.replace(cfg, steps=steps)
    return cfg


@pytest.fixture(scope="module")
def scene(tiny_scene_dir):
    return load_scene("replica", tiny_scene_dir)


def left_half_labels(scene) -> np.ndarray:
    labels = scene.labels[scene.train_ids].astype(np.int64)
    labels[:, :, scene.image_size[0] // 2 :] = -1
    return labels


@pytest.fixture(scope="module")
def fitted(scene):
    """name -> (field fitted with labels on the left half of every training frame, its TrainStats)."""
    cache: dict[str, tuple[FieldModel, object]] = {}

    def get(name: str):
        if name not in cache:
            cls = get_adapter(name)
            field = cls.create(scene, small_config(cls), CPU, seed=0)
            cache[name] = field, field.fit(scene, left_half_labels(scene), progress=False)
        return cache[name]

    return get


def probe_rays(scene, n: int = 97):
    """n fixed pixels of the first two training frames, as world rays."""
    w, h = scene.image_size
    g = np.random.default_rng(0)
    o, d = [], []
    for f in scene.train_ids[:2]:
        oo, dd = pixel_rays(scene.intrinsics[f], scene.poses[f], g.integers(0, w, n // 2 + 1), g.integers(0, h, n // 2 + 1))
        o.append(oo)
        d.append(dd)
    o, d = np.concatenate(o)[:n], np.concatenate(d)[:n]
    return torch.from_numpy(o.astype(np.float32)), torch.from_numpy(d.astype(np.float32))


def same_render(a, b) -> bool:
    return torch.equal(a.logits, b.logits) and torch.equal(a.depth, b.depth) and (
        (a.rgb is None and b.rgb is None) or torch.equal(a.rgb, b.rgb)
    )


def check_render(out, n: int, num_classes: int, far: float) -> None:
    assert out.logits.shape == (n, num_classes) and out.logits.dtype == torch.float32
    assert out.depth.shape == (n,)
    assert torch.isfinite(out.logits).all() and torch.isfinite(out.depth).all()
    assert ((out.depth >= 0) & (out.depth <= far * (1 + 1e-5))).all()
    if out.rgb is not None:
        assert out.rgb.shape == (n, 3) and ((out.rgb >= 0) & (out.rgb <= 1)).all()
    assert out.features is not None and out.features.shape[0] == n and torch.isfinite(out.features).all()


def accuracy_right_half(field, scene) -> float:
    w, h = scene.image_size
    pred = np.stack([field.render_frame(scene, int(f)).logits.argmax(-1).numpy().reshape(h, w) for f in scene.train_ids])
    gt = scene.labels[scene.train_ids]
    return compute_metrics(gt[:, :, w // 2 :], pred[:, :, w // 2 :], scene.num_classes).accuracy


def test_there_are_adapters_of_both_kinds():
    assert {"semantic_nerf", "hash_grid"} <= set(TRAINABLE) and "onnx" in RENDER_ONLY


@pytest.mark.parametrize("name", NAMES)
def test_every_adapter_loads_under_its_name(name):
    cls = get_adapter(name)  # an InputError here names the adapter and why it failed to import
    assert issubclass(cls, FieldModel) and cls.name == name
    assert issubclass(cls.config_class, FieldConfig)


# ----- trainable adapters --------------------------------------------------------------------


@pytest.mark.parametrize("name", TRAINABLE)
def test_presets_are_instances_of_the_adapters_config_class(name):
    cls = get_adapter(name)
    assert cls.presets, f"{name} declares no presets"
    for key, cfg in cls.presets.items():
        assert type(cfg) is cls.config_class, key
        assert cls.preset(key) is cfg
    with pytest.raises(InputError, match=rf"no_such_preset.*{name}"):
        cls.preset("no_such_preset")


@pytest.mark.parametrize("name", TRAINABLE)
def test_seed_decides_the_weights_and_fit_continues(scene, name):
    cls = get_adapter(name)
    cfg = small_config(cls, steps=8)
    labels = scene.labels[scene.train_ids].astype(np.int64)
    rays = probe_rays(scene)
    fields = [cls.create(scene, cfg, CPU, seed=s) for s in (3, 3, 4)]
    before = [f.render_rays(*rays) for f in fields]
    assert same_render(before[0], before[1]) and not same_render(before[0], before[2])
    for f in fields:
        f.fit(scene, labels, progress=False)
    after = [f.render_rays(*rays) for f in fields]
    assert same_render(after[0], after[1]) and not same_render(after[0], after[2])
    assert not same_render(before[0], after[0])
    # A second fit continues from the current weights: it neither restarts nor leaves them as they were.
    fields[0].fit(scene, labels, progress=False)
    assert not same_render(fields[0].render_rays(*rays), after[1])


@pytest.mark.parametrize("name", TRAINABLE)
def test_render_shapes_and_finite_values(scene, fitted, name):
    field, stats = fitted(name)
    assert field.device == CPU
    assert stats.steps == getattr(small_config(type(field)), "steps", stats.steps) and np.isfinite(stats.final_loss)
    o, d = probe_rays(scene, 37)
    check_render(field.render_rays(o, d), 37, scene.num_classes, scene.far)
    check_render(field.render_rays(o[:0], d[:0]), 0, scene.num_classes, scene.far)
    w, h = scene.image_size
    frame = field.render_frame(scene, int(scene.test_ids[0]))
    check_render(frame, w * h, scene.num_classes, scene.far)
    # Rays through the same pixels render the same, alone or among others (chunking is invisible).
    part = field.render_pixels(scene, int(scene.test_ids[0]), np.array([5, 17]), np.array([0, 30]))
    torch.testing.assert_close(part.logits, frame.logits[[0 * w + 5, 30 * w + 17]], atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("name", TRAINABLE)
def test_save_then_load_renders_bit_for_bit(scene, fitted, tmp_path, name):
    field, _ = fitted(name)
    path = tmp_path / "field.ckpt"
    field.save(path)
    back = type(field).load(path, CPU)
    assert type(back) is type(field) and back.device == CPU
    # Where an adapter keeps a config and a step count (VolumetricField does), they come back too.
    assert getattr(back, "config", None) == getattr(field, "config", None)
    assert getattr(back, "step", None) == getattr(field, "step", None)
    for f in (int(scene.test_ids[1]), int(scene.train_ids[0])):
        assert same_render(field.render_frame(scene, f), back.render_frame(scene, f))


@pytest.mark.parametrize("name", TRAINABLE)
def test_labels_on_the_left_half_spread_to_the_right_half(scene, fitted, name):
    field, _ = fitted(name)
    untrained = type(field).create(scene, small_config(type(field)), CPU, seed=0)
    before, after = accuracy_right_half(untrained, scene), accuracy_right_half(field, scene)
    print(f"{name}: right-half accuracy untrained {before:.3f}, trained on the left half {after:.3f}")
    assert after > before + 0.2 and after > 0.5, (before, after)


# ----- render-only adapters ------------------------------------------------------------------


@pytest.mark.parametrize("name", RENDER_ONLY)
def test_render_only_adapter_refuses_to_create(scene, name):
    cls = get_adapter(name)
    config = next(iter(cls.presets.values()), None) or cls.config_class()
    with pytest.raises(InputError):
        cls.create(scene, config, CPU, 0)


PAIRS = [(n, e) for n in RENDER_ONLY for e in EXPORTERS]


@pytest.mark.parametrize("name, exporter", PAIRS, ids=[f"{n}-from-{e}" for n, e in PAIRS])
def test_render_only_adapter_loads_an_exported_field(scene, fitted, tmp_path, name, exporter):
    source, _ = fitted(exporter)
    path = tmp_path / "field.onnx"
    source.export_onnx(path)
    field = get_adapter(name).load(path, CPU)
    assert field.device == CPU
    with pytest.raises(InputError):
        field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
    o, d = probe_rays(scene, 37)
    out = field.render_rays(o, d)
    check_render(out, 37, scene.num_classes, scene.far)
    ref = source.render_rays(o, d)
    assert out.rgb is None or out.rgb.shape == ref.rgb.shape
    w, h = scene.image_size
    check_render(field.render_frame(scene, int(scene.test_ids[0])), w * h, scene.num_classes, scene.far)
