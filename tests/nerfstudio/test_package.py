"""semal_plugin.integrations.nerfstudio is one package whose modules import one another without a
cycle, whose adapter module imports without nerfstudio, and whose first paths (named by installed
entry points, stored checkpoints and ns-train outputs) give the same objects."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import semal_plugin.integrations.nerfstudio as package

MODULES = sorted(p.stem for p in Path(package.__file__).parent.glob("*.py") if p.stem != "__init__")


def package_imports(name: str) -> set[str]:
    """The package's modules that module `name` imports, at its top or inside its functions."""
    tree = ast.parse((Path(package.__file__).parent / f"{name}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            found |= {node.module} if node.module else {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith(package.__name__ + "."):
            found.add(node.module.split(".")[3])
    return found & set(MODULES)


def test_the_modules_import_one_another_without_a_cycle():
    graph = {m: package_imports(m) for m in MODULES}
    assert graph["field"] >= {"loading", "frame"} and graph["dataparser"] >= {"frame"}, graph
    done: set[str] = set()

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert m not in path, f"import cycle: {' -> '.join((*path, m))}"
        if m not in done:
            for n in graph[m]:
                visit(n, (*path, m))
            done.add(m)

    for m in MODULES:
        visit(m, ())


def test_the_adapter_imports_without_importing_nerfstudio():
    code = ("import sys; import semal_plugin.integrations.nerfstudio.field; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'nerfstudio'))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "[]"


def test_the_first_paths_give_the_same_objects():
    from extras import extra

    extra("nerfstudio", "nerfstudio")
    import semal_plugin.nerfstudio_plugin as old_plugin
    from semal_plugin.field import get_adapter
    from semal_plugin.integrations.nerfstudio import dataparser, field, loading, model

    assert field.NerfstudioField is get_adapter("nerfstudio")
    assert old_plugin.semal_data is dataparser.semal_data and old_plugin.SemalDataParserConfig is dataparser.SemalDataParserConfig
    # A checkpoint written before the move names the model config by its first path.
    cfg = loading.ns_model_config(field.NerfstudioField.presets["tiny"])
    import yaml

    text = yaml.dump(cfg).replace("semal_plugin.integrations.nerfstudio.model.", "semal_plugin.nerfstudio_plugin.")
    assert "semal_plugin.nerfstudio_plugin.SizedSemanticNerfWModelConfig" in text
    back = loading.ConfigLoader.load(text)
    assert type(back) is model.SizedSemanticNerfWModelConfig and back._target is model.SizedSemanticNerfWModel
