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


@pytest.fixture(scope="session")
def dense_run(tiny_scene_dir, tmp_path_factory) -> Path:
    """A person run whose labels are at half the scene's size (32x24 of the 64x48 room) and whose
    step 0 holds 60% of the regions, so that neighbouring regions share a zoomed view (read-only)."""
    out = tmp_path_factory.mktemp("person-dense") / "run"
    assert cli(*run_args(tiny_scene_dir, out, "--initial-fraction", "0.6", "--model-config.image_width", "32")) == 0
    return out


@pytest.fixture
def dense_copy(dense_run, tmp_path) -> Path:
    dst = tmp_path / "dense"
    shutil.copytree(dense_run, dst)
    return dst
