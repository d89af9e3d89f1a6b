"""Shared fixtures: every test writes its data on the fly into temporary directories."""

import os
import tempfile
from pathlib import Path

import pytest

# Keep tests off the user's cache: the built-in scene and SEEDS caches go to a per-session folder.
os.environ.setdefault("SEMAL_PLUGIN_CACHE", tempfile.mkdtemp(prefix="semal-plugin-test-cache-"))
# One intra-op thread (set before torch is imported, inherited by the console-script subprocesses):
# the test fields are tiny, and on a shared 2-core machine a second OpenMP thread only spins;
# measured, tests/cli's three-round run took 149 s with two threads on a busy box and 9 s with one.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def two_threads():
    """2 intra-op threads for the test (the suite runs on one, above), so that a network built with
    split_k splits its GEMMs in 2 blocks."""
    import torch  # here: OMP_NUM_THREADS must be set before torch is first imported

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_scene_dir(tmp_path_factory) -> Path:
    """A tiny built-in room in the Replica layout (64x48, 40 frames: 8 train / 8 test)."""
    from semal_plugin.scene.synthetic import generate_synthetic

    out = tmp_path_factory.mktemp("tiny_room")
    return generate_synthetic(out, seed=0, width=64, height=48, num_frames=40)


@pytest.fixture(scope="session")
def ns_output(tiny_scene_dir, tmp_path_factory) -> Path:
    """config.yml of `ns-train semantic-nerfw --data <tiny room> ... semal-data` (4 iterations);
    skips where the [nerfstudio] extra is not installed, fails where it should be."""
    from extras import extra
    from ns_train import ns_train

    extra("nerfstudio", "nerfstudio")
    return ns_train(tmp_path_factory.mktemp("ns_outputs"), ["--data", str(tiny_scene_dir), "semal-data", "--kind", "replica"])
