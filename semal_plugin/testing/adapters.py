"""The adapter contract suite: `check_adapter(name_or_class)` (docs/extending.md#checking-a-plugin).

Every promise of docs/extending.md#the-fieldmodel-contract that a run relies on, checked on a tiny
built-in room the suite renders itself (`tiny_scene`). Trainable adapters: presets, seeded creation
and a fit that continues, render shapes and dtypes (empty batches too), checkpoints that render
bit for bit, and labels that spread to unlabelled pixels; an adapter that `ExportsOnnx` must write
a field every render-only adapter renders. Render-only adapters (`trainable = False`, e.g. `onnx`):
create and fit refuse, and a field exported by a trainable adapter loads and renders.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np
import torch

from ..errors import InputError
from ..field.base import ExportsOnnx, FieldConfig, FieldModel, get_adapter
from ..geometry.rays import pixel_rays
from ..plugins import ADAPTER_GROUP, available
from ..scene import Scene
from .core import CheckResult, expect, run_check
from .scene import tiny_scene

# Fields fitted once per (adapter, device, scene), shared by the suites of one process (a render-only
# adapter's check reuses the exporter's fitted field).
_FITTED: dict[tuple, tuple[FieldModel, object, Scene, Scene]] = {}


def small_config(cls: type[FieldModel], steps: int | None = None, preset: str | None = None) -> FieldConfig:
    """The adapter's test-sized config: `preset`, else its "tiny" preset, else its first; `steps`
    replaced where the config has them."""
    name = preset or ("tiny" if "tiny" in cls.presets else next(iter(cls.presets), None))
    cfg = cls.preset(name) if name is not None else cls.config_class()
    if steps is not None and "steps" in {f.name for f in dataclasses.fields(cfg)}:
        cfg = dataclasses.replace(cfg, steps=steps)
    return cfg


def working_scene(scene: Scene, config: FieldConfig) -> Scene:
    """The scene as the loop hands it to a field: resized to config.image_width (never upsampled)."""
    w, h = scene.image_size
    return scene.resized(config.image_width, max(1, round(config.image_width * h / w))) if 0 < config.image_width < w else scene


def left_half_labels(scene: Scene) -> np.ndarray:
    labels = scene.labels[scene.train_ids].astype(np.int64)
    labels[:, :, scene.image_size[0] // 2 :] = -1
    return labels


def probe_rays(scene: Scene, n: int = 97) -> tuple[torch.Tensor, torch.Tensor]:
    """n fixed pixels of the first two training frames, as world rays."""
    w, h = scene.image_size
    g = np.random.default_rng(0)
    o, d = [], []
    for f in scene.train_ids[:2]:
        oo, dd = pixel_rays(scene.intrinsics[f], scene.poses[f], g.integers(0, w, n // 2 + 1), g.integers(0, h, n // 2 + 1))
        o.append(oo)
        d.append(dd)
    return torch.from_numpy(np.concatenate(o)[:n].astype(np.float32)), torch.from_numpy(np.concatenate(d)[:n].astype(np.float32))


def same_render(a, b) -> bool:
    return torch.equal(a.logits, b.logits) and torch.equal(a.depth, b.depth) and (
        (a.rgb is None and b.rgb is None) or (a.rgb is not None and b.rgb is not None and torch.equal(a.rgb, b.rgb))
    )


def check_render(out, n: int, num_classes: int, far: float, device: torch.device) -> None:
    """The RenderOutput promises for n rays (docs/extending.md#the-fieldmodel-contract)."""
    expect(out.logits.shape == (n, num_classes), f"logits of {n} rays have shape {tuple(out.logits.shape)}, expected ({n}, {num_classes})")
    expect(out.logits.dtype == torch.float32, f"logits are {out.logits.dtype}, expected torch.float32")
    expect(out.depth.shape == (n,), f"depth of {n} rays has shape {tuple(out.depth.shape)}, expected ({n},)")
    expect(out.logits.device.type == device.type, f"logits are on {out.logits.device}, the field on {device}")
    expect(torch.isfinite(out.logits).all() and torch.isfinite(out.depth).all(), "logits or depth hold NaN or infinite values")
    expect(((out.depth >= 0) & (out.depth <= far * (1 + 1e-5))).all(), f"depth outside [0, far = {far}]")
    if out.rgb is not None:
        expect(out.rgb.shape == (n, 3), f"rgb of {n} rays has shape {tuple(out.rgb.shape)}, expected ({n}, 3)")
        expect(((out.rgb >= 0) & (out.rgb <= 1)).all(), "rgb outside [0, 1]")
    expect(out.features is not None, "features are None (leave them out of RenderOutput to get the logits)")
    expect(out.features.ndim == 2 and out.features.shape[0] == n, f"features of {n} rays have shape {tuple(out.features.shape)}, expected ({n}, D)")
    expect(torch.isfinite(out.features).all(), "features hold NaN or infinite values")


def accuracy_right_half(field: FieldModel, scene: Scene) -> float:
    from ..loop.metrics import compute_metrics

    w, h = scene.image_size
    pred = np.stack([field.render_frame(scene, int(f)).logits.argmax(-1).cpu().numpy().reshape(h, w) for f in scene.train_ids])
    gt = scene.labels[scene.train_ids]
    return compute_metrics(gt[:, :, w // 2 :], pred[:, :, w // 2 :], scene.num_classes).accuracy


def _loads(name: str) -> type[FieldModel] | None:
    try:
        return get_adapter(name)
    except InputError:
        return None


def render_only_adapters() -> list[str]:
    """Installed adapters with `trainable = False` (the renderers of exported fields)."""
    return [n for n in sorted(available(ADAPTER_GROUP)) if (c := _loads(n)) is not None and not c.trainable]


class AdapterSuite:
    """The checks that apply to one adapter; `run(check)` runs one, `run_all()` all of them.

    adapter: an entry-point name (then `name` must be that name) or a FieldModel subclass.
    scene: default the tiny built-in room; preset: default "tiny", else the adapter's first;
    exporter: the trainable adapter whose ONNX export a render-only adapter must render.
    """

    TRAINABLE = (
        "presets_are_config_instances", "seed_decides_the_weights_and_fit_continues", "render_shapes_and_finite_values",
        "save_then_load_renders_bit_for_bit", "a_loaded_field_trains_on_exactly", "labels_spread_to_unlabelled_pixels",
    )

    def __init__(self, adapter: str | type[FieldModel], scene: Scene | None = None, device: str = "cpu",
                 preset: str | None = None, exporter: str | type[FieldModel] = "semantic_nerf"):
        self.entry_name = adapter if isinstance(adapter, str) else None
        self.cls: type[FieldModel] | None = None
        self.load_error = ""
        if isinstance(adapter, str):
            try:
                self.cls = get_adapter(adapter)
            except InputError as e:
                self.load_error = str(e)
        else:
            self.cls = adapter
        self.device = torch.device(device)
        self.preset = preset
        self.exporter = exporter
        self._scene = scene

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            self._scene = tiny_scene()
        return self._scene

    def checks(self) -> list[str]:
        cls = self.cls
        names = ["loads_under_its_name"]
        if cls is None or not (isinstance(cls, type) and issubclass(cls, FieldModel)):
            return names
        names.append("config_is_a_frozen_dataclass")
        if not cls.trainable:
            return names + ["refuses_to_create", "renders_an_exported_field"]
        names += list(self.TRAINABLE)
        if issubclass(cls, ExportsOnnx):
            names += [f"onnx_export_renders_in_{ro}" for ro in render_only_adapters()]
        return names

    def run(self, check: str) -> CheckResult:
        if check.startswith("onnx_export_renders_in_"):
            ro = check.removeprefix("onnx_export_renders_in_")
            return run_check(check, lambda: self._exported_renders(get_adapter(ro), self.cls), f"{ro} loads and renders this field's ONNX export")
        fn = getattr(self, "check_" + check)
        return run_check(check, fn, (fn.__doc__ or check).strip().splitlines()[0])

    def run_all(self) -> list[CheckResult]:
        return [self.run(c) for c in self.checks()]

    # ----- helpers -------------------------------------------------------------------------
    def config(self, steps: int | None = None) -> FieldConfig:
        return small_config(self.cls, steps, self.preset)

    def fitted(self, cls: type[FieldModel] | None = None):
        """(field fitted with labels on the left half of every training frame, its TrainStats, the
        working scene it was fitted on)."""
        cls = cls or self.cls
        preset = self.preset if cls is self.cls else None
        cfg = small_config(cls, None, preset)
        key = (cls, str(self.device), id(self.scene), preset)
        if key not in _FITTED or _FITTED[key][3] is not self.scene:  # (an id is reused once its scene is gone)
            scene = working_scene(self.scene, cfg)
            field = cls.create(scene, cfg, self.device, seed=0)
            _FITTED[key] = field, field.fit(scene, left_half_labels(scene), progress=False), scene, self.scene
        return _FITTED[key][:3]

    # ----- every adapter -------------------------------------------------------------------
    def check_loads_under_its_name(self) -> None:
        """the adapter imports, is a FieldModel and its `name` is its entry-point name"""
        expect(self.cls is not None, self.load_error)
        expect(isinstance(self.cls, type) and issubclass(self.cls, FieldModel), f"{self.cls!r} is not a FieldModel subclass")
        if self.entry_name is not None:
            expect(self.cls.name == self.entry_name, f"name is {self.cls.name!r}, its entry point {self.entry_name!r}")
        expect(bool(self.cls.name), "name is empty: set it to the entry-point name")
        expect(isinstance(self.cls.config_class, type) and issubclass(self.cls.config_class, FieldConfig),
               f"config_class {self.cls.config_class!r} does not subclass FieldConfig")

    def check_config_is_a_frozen_dataclass(self) -> None:
        """config_class is a frozen dataclass (a preset is an immutable value)"""
        params = getattr(self.cls.config_class, "__dataclass_params__", None)
        expect(params is not None and params.frozen, f"{self.cls.config_class.__name__} is not a @dataclass(frozen=True)")

    # ----- trainable adapters --------------------------------------------------------------
    def check_presets_are_config_instances(self) -> None:
        """every preset is an instance of config_class; an unknown preset is an InputError naming it"""
        cls = self.cls
        expect(cls.presets, f"{cls.name} declares no presets")
        for key, cfg in cls.presets.items():
            expect(type(cfg) is cls.config_class, f"preset {key!r} is a {type(cfg).__name__}, not a {cls.config_class.__name__}")
            expect(cls.preset(key) is cfg, f"preset({key!r}) is not presets[{key!r}]")
        try:
            cls.preset("no_such_preset")
        except InputError as e:
            expect("no_such_preset" in str(e) and cls.name in str(e), f"the error for an unknown preset names neither it nor the model: {e}")
        else:
            raise AssertionError("preset('no_such_preset') did not raise InputError")

    def check_seed_decides_the_weights_and_fit_continues(self) -> None:
        """the same seed gives the same field, another seed another; a second fit continues"""
        cls, cfg = self.cls, self.config(steps=8)
        scene = working_scene(self.scene, cfg)
        labels = scene.labels[scene.train_ids].astype(np.int64)
        rays = [t.to(self.device) for t in probe_rays(scene)]
        fields = [cls.create(scene, cfg, self.device, seed=s) for s in (3, 3, 4)]
        before = [f.render_rays(*rays) for f in fields]
        expect(same_render(before[0], before[1]), "two fields created with seed 3 render differently")
        expect(not same_render(before[0], before[2]), "fields created with seeds 3 and 4 render the same")
        for f in fields:
            f.fit(scene, labels, progress=False)
        after = [f.render_rays(*rays) for f in fields]
        expect(same_render(after[0], after[1]), "two seed-3 fields fitted alike render differently")
        expect(not same_render(after[0], after[2]), "fitted seed-3 and seed-4 fields render the same")
        expect(not same_render(before[0], after[0]), "fit left the field as it was")
        fields[0].fit(scene, labels, progress=False)
        expect(not same_render(fields[0].render_rays(*rays), after[1]), "a second fit did not change the field (it must continue training)")

    def check_render_shapes_and_finite_values(self) -> None:
        """render_rays: float32 logits [N,C], depth [N] in [0, far], rgb [N,3] in [0,1], features [N,D]; empty batches"""
        field, stats, scene = self.fitted()
        expect(field.device == self.device, f"field.device is {field.device}, created on {self.device}")
        steps = getattr(self.config(), "steps", stats.steps)
        expect(stats.steps == steps, f"fit reported {stats.steps} steps, the config has {steps}")
        expect(np.isfinite(stats.final_loss), f"final_loss is {stats.final_loss}")
        o, d = (t.to(self.device) for t in probe_rays(scene, 37))
        args = (scene.num_classes, scene.far, self.device)
        check_render(field.render_rays(o, d), 37, *args)
        check_render(field.render_rays(o[:0], d[:0]), 0, *args)
        w, h = scene.image_size
        frame = field.render_frame(scene, int(scene.test_ids[0]))
        check_render(frame, w * h, *args)
        # Rays through the same pixels render the same, alone or among others (chunking is invisible).
        part = field.render_pixels(scene, int(scene.test_ids[0]), np.array([5, 17]), np.array([0, 30]))
        expect(torch.allclose(part.logits, frame.logits[[0 * w + 5, 30 * w + 17]], atol=1e-4, rtol=1e-4),
               "two pixels render differently alone than within their frame")

    def check_save_then_load_renders_bit_for_bit(self) -> None:
        """save then load gives a field that renders bit for bit (and its config and step)"""
        field, _, scene = self.fitted()
        with TemporaryDirectory(prefix="semal-check-") as tmp:
            path = Path(tmp) / "field.ckpt"
            field.save(path)
            back = type(field).load(path, self.device)
        expect(type(back) is type(field), f"load returned a {type(back).__name__}")
        expect(back.device == self.device, f"loaded on {back.device}, asked for {self.device}")
        # Where an adapter keeps a config and a step count (VolumetricField does), they come back too.
        expect(getattr(back, "config", None) == getattr(field, "config", None), "the loaded field's config differs")
        expect(getattr(back, "step", None) == getattr(field, "step", None), "the loaded field's step differs")
        for f in (int(scene.test_ids[1]), int(scene.train_ids[0])):
            expect(same_render(field.render_frame(scene, f), back.render_frame(scene, f)), f"frame {f} renders differently after load")

    def check_a_loaded_field_trains_on_exactly(self) -> None:
        """fit, save, load, fit gives the field that fit, fit gives: the checkpoint carries the optimiser's and the random state (a warm resume)"""
        cls, cfg = self.cls, self.config(steps=8)
        scene = working_scene(self.scene, cfg)
        labels = left_half_labels(scene)
        rays = [t.to(self.device) for t in probe_rays(scene)]
        on, resumed = (cls.create(scene, cfg, self.device, seed=5) for _ in range(2))
        for f in (on, resumed):
            f.fit(scene, labels, progress=False)
        with TemporaryDirectory(prefix="semal-check-") as tmp:
            resumed.save(Path(tmp) / "field.ckpt")
            resumed = cls.load(Path(tmp) / "field.ckpt", self.device)
        for f in (on, resumed):
            f.fit(scene, labels, progress=False)
        expect(same_render(on.render_rays(*rays), resumed.render_rays(*rays)),
               "a field that trained on after save and load renders differently from one that trained on without: "
               "save must keep the optimiser's state and the random generator's")

    def check_labels_spread_to_unlabelled_pixels(self) -> None:
        """labels on the left half of every frame raise the accuracy on the right half"""
        field, _, scene = self.fitted()
        untrained = self.cls.create(scene, self.config(), self.device, seed=0)
        before, after = accuracy_right_half(untrained, scene), accuracy_right_half(field, scene)
        expect(after > before + 0.2 and after > 0.5,
               f"right-half accuracy {after:.3f} after fitting the left half, {before:.3f} untrained (needs > 0.5 and +0.2)")

    # ----- render-only adapters ------------------------------------------------------------
    def check_refuses_to_create(self) -> None:
        """create refuses with an InputError (the field is trained elsewhere)"""
        cls = self.cls
        config = next(iter(cls.presets.values()), None) or cls.config_class()
        try:
            cls.create(self.scene, config, self.device, 0)
        except InputError:
            return
        raise AssertionError("create did not raise InputError")

    def check_renders_an_exported_field(self) -> None:
        """loads and renders a field exported by a trainable adapter; fit refuses"""
        source = self.exporter if isinstance(self.exporter, type) else get_adapter(self.exporter)
        self._exported_renders(self.cls, source)

    def _exported_renders(self, render_only: type[FieldModel], exporter: type[FieldModel]) -> None:
        source, _, scene = self.fitted(exporter)
        with TemporaryDirectory(prefix="semal-check-") as tmp:
            path = Path(tmp) / "field.onnx"
            source.export_onnx(path)
            field = render_only.load(path, self.device)
        expect(field.device == self.device, f"loaded on {field.device}, asked for {self.device}")
        try:
            field.fit(scene, scene.labels[scene.train_ids].astype(np.int64), progress=False)
        except InputError:
            pass
        else:
            raise AssertionError(f"{render_only.name}: fit did not raise InputError")
        o, d = (t.to(self.device) for t in probe_rays(scene, 37))
        out = field.render_rays(o, d)
        check_render(out, 37, scene.num_classes, scene.far, self.device)
        ref = source.render_rays(o, d)
        expect(out.rgb is None or out.rgb.shape == ref.rgb.shape, "rgb of the export has another shape than the source's")
        w, h = scene.image_size
        check_render(field.render_frame(scene, int(scene.test_ids[0])), w * h, scene.num_classes, scene.far, self.device)


def check_adapter(adapter: str | type[FieldModel], scene: Scene | None = None, device: str = "cpu",
                  preset: str | None = None) -> list[CheckResult]:
    """Every contract check that applies to the adapter (an entry-point name or a FieldModel
    subclass), as (check name, passed, message); docs/extending.md#checking-a-plugin."""
    return AdapterSuite(adapter, scene, device, preset).run_all()
