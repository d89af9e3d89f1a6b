"""The SEEDS request bound (loop/regions.py): OpenCV's SEEDS segfaults or hangs when asked for a
block grid the image cannot hold, so the request is checked before OpenCV is called."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from semal_plugin.errors import InputError
from semal_plugin.loop.regions import SeedsParams, seeds_grid_fits, seeds_limit, seeds_superpixels


def test_known_answers_at_80x60():
    # n = 1281: nh = floor(sqrt(1281 * 60 / 80)) = 30, nw = 30 * 80 // 60 = 40: 2 * 40 <= 80, 2 * 30 <= 60.
    assert seeds_grid_fits(80, 60, 1281)
    # n = 1282: nh = floor(sqrt(961.5)) = 31, nw = 41: 2 * 41 > 80.
    assert not seeds_grid_fits(80, 60, 1282)
    assert seeds_limit(80, 60) == 1281
    # OpenCV raises every request to 10 superpixels: a 3x2 image cannot hold its 2 x 3 grid twice over.
    assert seeds_limit(3, 2) == 0 and not seeds_grid_fits(3, 2, 1)


@pytest.mark.parametrize("size", [(6, 6), (20, 15), (37, 11), (80, 60)])
def test_limit_is_the_largest_request_that_fits(size):
    w, h = size
    fits = [n for n in range(1, w * h + 1) if seeds_grid_fits(w, h, n)]
    assert seeds_limit(w, h) == max(fits)


@pytest.mark.parametrize("size", [(6, 6), (20, 15), (80, 60)])
def test_opencv_runs_at_the_limit(size):
    """The real cv2 at the bound, in a child process so that a crash fails the test, not the suite."""
    w, h = size
    code = (
        "import numpy as np, sys; from semal_plugin.loop.regions import SeedsParams, seeds_superpixels;"
        f"img = (np.random.default_rng(0).random(({h}, {w}, 3)) * 255).astype(np.uint8);"
        f"print(seeds_superpixels(img, SeedsParams(superpixels={seeds_limit(w, h)})).max() + 1)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) >= 1


def test_request_beyond_the_limit_is_refused_before_opencv():
    img = np.zeros((60, 80, 3), np.uint8)
    with pytest.raises(InputError, match="at most 1281"):
        seeds_superpixels(img, SeedsParams(superpixels=1282))
    with pytest.raises(InputError, match="too small for SEEDS"):
        seeds_superpixels(np.zeros((2, 3, 3), np.uint8), SeedsParams(superpixels=300))
