"""read_image: one InputError naming the file, and nothing from OpenCV's own logging on stderr."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from semal_plugin.errors import InputError
from semal_plugin.scene.io import read_image


def test_corrupt_png_is_one_error_and_opencv_stays_quiet(tmp_path, capfd):
    bad = tmp_path / "rgb_0.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"0" * 50)  # a PNG signature and no IHDR: OpenCV logs an ERROR line
    capfd.readouterr()
    with pytest.raises(InputError, match="rgb_0.png: cannot decode"):
        read_image(bad, cv2.IMREAD_UNCHANGED)
    assert capfd.readouterr().err == ""


def test_logging_level_is_restored(tmp_path):
    good = tmp_path / "ok.png"
    cv2.imwrite(str(good), np.zeros((2, 2, 3), np.uint8))
    level = cv2.utils.logging.getLogLevel()
    assert read_image(good, cv2.IMREAD_UNCHANGED).shape == (2, 2, 3)
    assert cv2.utils.logging.getLogLevel() == level
