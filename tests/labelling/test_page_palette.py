"""The labelling page's class colours (session.page_palette) stay far apart in CIELAB, farther than
the export's palette, and away from the page's outline magenta and void grey."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from semal_plugin.labelling.session import page_palette
from semal_plugin.tools.export import class_palette


def _lab(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.asarray(rgb, np.uint8).reshape(1, -1, 3).astype(np.float32) / 255, cv2.COLOR_RGB2LAB)[0]


def _min_distance(rgb: np.ndarray) -> float:
    lab = _lab(rgb)
    d = np.linalg.norm(lab[:, None] - lab[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(d.min())


@pytest.mark.parametrize("n", [5, 13, 25])
def test_page_colours_are_far_apart_and_farther_than_the_exports(n):
    p = page_palette(n)
    assert p.shape == (n, 3) and p.dtype == np.uint8 and len({tuple(c) for c in p}) == n
    assert _min_distance(p) >= 30  # CIE76: 2.3 is a just-noticeable difference
    assert _min_distance(p) > _min_distance(class_palette(n))  # the export pairs 25 classes 7.8 apart
    reserved = _lab([[255, 0, 255], [40, 40, 40]])
    assert np.linalg.norm(_lab(p)[:, None] - reserved[None], axis=-1).min() >= 30
    assert np.array_equal(p, page_palette(n))  # the same colours on every start


def test_the_page_serves_them(run_copy):
    from semal_plugin.labelling.session import open_labelling

    lab = open_labelling(run_copy)
    colours = np.array([c["colour"] for c in lab.classes()])
    assert np.array_equal(colours, page_palette(lab.scene.num_classes))
