"""Tests of an optional extra skip where it is not installed, and fail where scripts/setup.sh
installed it (it records the extras in the venv): CI, which installs every extra, never skips."""

import importlib
import sys
from pathlib import Path

import pytest


def installed_extras() -> set[str]:
    marker = Path(sys.prefix) / "semal-plugin-extras"
    return set(marker.read_text().split()) if marker.is_file() else set()


def extra(name: str, module: str):
    """`module` imported, or the calling test module skipped unless the extra `name` was set up."""
    if name in installed_extras():
        return importlib.import_module(module)  # must import: an ImportError fails the tests
    return pytest.importorskip(module, reason=f"the [{name}] extra is not installed (scripts/setup.sh --with-{name})")
