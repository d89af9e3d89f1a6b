"""docs/extending.md cannot rot: its templates run through the contract suites, the plain
FieldModel template is the file that tests/plugins ships, and the anchors code cites exist."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

from semal_plugin import ExportsOnnx, FieldModel, TrainsInSteps, VolumetricField
from semal_plugin.scene import load_scene
from semal_plugin.testing import AdapterSuite, check_strategy

ROOT = Path(__file__).resolve().parents[2]
PAGE = (ROOT / "docs" / "extending.md").read_text()
TEMPLATES = dict(re.findall(r"<!-- template: (\w+) -->.*?```python\n(.*?)```", PAGE, re.S))
ANCHORS = ("the-fieldmodel-contract", "volumetricfield", "optional-capabilities", "writing-a-strategy",
           "installing-a-plugin", "checking-a-plugin")


def template(name: str) -> types.ModuleType:
    """The page's code block `name`, executed as a module of that name."""
    module = types.ModuleType(f"extending_{name}")
    sys.modules[module.__name__] = module  # dataclasses resolve their annotations through it
    exec(compile(TEMPLATES[name], f"docs/extending.md:{name}", "exec"), module.__dict__)
    return module


def anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_the_page_has_the_anchors_code_cites():
    assert set(ANCHORS) <= {anchor(h) for h in re.findall(r"^#+ (.+)$", PAGE, re.M)}


def test_the_plain_template_is_the_plugin_that_tests_ship():
    shipped = ROOT / "tests" / "plugins" / "semal_tiny_field" / "semal_tiny_field" / "voxels.py"
    assert TEMPLATES["voxel_grid"] == shipped.read_text()


@pytest.fixture(scope="module")
def scene(tiny_scene_dir):
    return load_scene("replica", tiny_scene_dir)


@pytest.mark.parametrize("name, cls, base", [("voxel_grid", "VoxelGrid", FieldModel), ("fourier_mlp", "FourierField", VolumetricField)])
def test_field_templates_pass_the_adapter_contract(scene, name, cls, base):
    field = getattr(template(name), cls)
    assert issubclass(field, base) and field.name == name
    assert issubclass(field, TrainsInSteps) == issubclass(field, ExportsOnnx) == (base is VolumetricField)
    suite = AdapterSuite(field, scene=scene)
    results = [suite.run(c) for c in suite.checks()]
    assert {"labels_spread_to_unlabelled_pixels", "save_then_load_renders_bit_for_bit"} <= {r.name for r in results}
    assert all(r.passed for r in results), [r for r in results if not r.passed]
    assert ("onnx_export_renders_in_onnx" in suite.checks()) == (base is VolumetricField)


def test_strategy_template_passes_the_strategy_contract():
    results = check_strategy(template("largest_uncertain").LargestUncertain)
    assert len(results) > 5 and all(r.passed for r in results), [r for r in results if not r.passed]
