"""Person runs on the tiny room, stopped at labelling step 0."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from person import cli, run_args


@pytest.fixture(scope="session")
def stopped_run(tiny_scene_dir, tmp_path_factory) -> Path:
    """A person run on the tiny room stopped at labelling step 0 (read-only: copy it)."""
    out = tmp_path_factory.mktemp("person") / "run"
    assert cli(*run_args(tiny_scene_dir, out)) == 0
    return out


@pytest.fixture
def run_copy(stopped_run, tmp_path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(stopped_run, dst)
    return dst
