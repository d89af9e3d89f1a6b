"""The adapter contract (docs/extending.md#the-fieldmodel-contract), checked on every installed adapter.

The checks are the shipped suite's (semal_plugin.testing.AdapterSuite, which `semal-plugin
check-adapter` runs too); this file parametrises over installed adapter x applicable check, so a
third-party adapter on the path is checked as well. Trainable adapters: presets, seeded creation,
render shapes, checkpoints, labels that spread to unlabelled pixels, and ONNX exports that the
render-only adapters render; render-only ones (`onnx`): create/fit refuse, and an exported field
loads and renders.
"""

from __future__ import annotations

import pytest

from extras import extra

from semal_plugin import ExportsOnnx
from semal_plugin.errors import InputError
from semal_plugin.field import get_adapter
from semal_plugin.plugins import ADAPTER_GROUP, available
from semal_plugin.scene import load_scene
from semal_plugin.testing import AdapterSuite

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
    """None when the adapter does not even load (its loads_under_its_name check says why)."""
    try:
        return bool(get_adapter(name).trainable)
    except InputError:
        return None


TRAINABLE = [n for n in NAMES if _trainable(n)]
RENDER_ONLY = [n for n in NAMES if _trainable(n) is False]
CASES = [(name, check) for name in NAMES for check in AdapterSuite(name).checks()]


@pytest.fixture(scope="module")
def suite(tiny_scene_dir):
    """name -> its AdapterSuite on tests/conftest.py's tiny room (one scene object: the suites share
    their fitted fields, so a render-only adapter renders the export of a field fitted once)."""
    scene = load_scene("replica", tiny_scene_dir)
    suites: dict[str, AdapterSuite] = {}

    def get(name: str) -> AdapterSuite:
        if name not in suites:
            suites[name] = AdapterSuite(name, scene=scene)
        return suites[name]

    return get


def test_there_are_adapters_of_both_kinds():
    assert {"semantic_nerf", "hash_grid"} <= set(TRAINABLE) and "onnx" in RENDER_ONLY


def test_every_check_applies_where_it_should():
    """A trainable exporter gets every trainable check and one ONNX check per render-only adapter;
    a render-only adapter its own two; an adapter that does not load only the loading check."""
    assert issubclass(get_adapter("hash_grid"), ExportsOnnx) and not issubclass(get_adapter("onnx"), ExportsOnnx)
    common = ["loads_under_its_name", "config_is_a_frozen_dataclass"]
    assert AdapterSuite("hash_grid").checks() == common + list(AdapterSuite.TRAINABLE) + [f"onnx_export_renders_in_{n}" for n in RENDER_ONLY]
    assert AdapterSuite("onnx").checks() == common + ["refuses_to_create", "renders_an_exported_field"]
    broken = AdapterSuite("no_such_adapter")
    assert broken.checks() == ["loads_under_its_name"]
    result = broken.run("loads_under_its_name")
    assert not result.passed and "unknown model 'no_such_adapter'" in result.message


@pytest.mark.parametrize("name, check", CASES, ids=[f"{n}-{c}" for n, c in CASES])
def test_adapter_contract(suite, name, check):
    result = suite(name).run(check)
    print(f"{name}: {result.name}: {result.message}")
    assert result.name == check
    assert result.passed, f"{name}: {check}: {result.message}"
