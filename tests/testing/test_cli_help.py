"""Every option of every command has its own --help line: tyro attaches a comment above a field to
every field that follows it, so each field must carry a docstring of its own (issue 25)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap

import pytest

from semal_plugin.cli.main import COMMANDS, LABEL
from semal_plugin.tools.bench_commands import BENCH

CLASSES = {**COMMANDS, **{f"bench {k}": v for k, v in BENCH.items()}, **{f"label {k}": v for k, v in LABEL.items()}}


def field_docstrings(cls: type) -> dict[str, str]:
    """field -> the string literal right under it, over the dataclasses cls is built from."""
    out: dict[str, str] = {}
    for base in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(base) or base is object:
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(base))).body[0].body
        for stmt, nxt in zip(body, body[1:] + [None]):
            if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
                doc = nxt.value.value if isinstance(nxt, ast.Expr) and isinstance(getattr(nxt, "value", None), ast.Constant) else None
                out[stmt.target.id] = doc if isinstance(doc, str) else ""
    return out


@pytest.mark.parametrize("command", sorted(CLASSES))
def test_every_field_has_its_own_docstring(command):
    cls = CLASSES[command]
    docs = field_docstrings(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name, "").strip()]
    assert not missing, f"{command}: fields without a docstring: {missing}"
