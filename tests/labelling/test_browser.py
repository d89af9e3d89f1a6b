"""The labelling page in a real browser (Debian's chromium driven by playwright): label by clicks,
a brush stroke and undo, reload, and the saved label maps are exactly what was clicked."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from extras import extra

from semal_plugin.labelling.server import start_in_thread
from semal_plugin.labelling.session import open_labelling
from semal_plugin.loop.oracle import NOT_LABELLED

CHROMIUM = Path(os.environ.get("SEMAL_PLUGIN_CHROMIUM", "/usr/bin/chromium"))
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"{CHROMIUM} is absent (apt-get install chromium)")


def inner_pixel(mask: np.ndarray) -> tuple[int, int]:
    """(x, y) of the pixel deepest inside a region: a click there cannot miss it."""
    d = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
    y, x = np.unravel_index(np.argmax(d), d.shape)
    return int(x), int(y)


@pytest.fixture
def browser():
    sync_api = extra("label", "playwright.sync_api")  # fails where scripts/setup.sh installed the [label] extra
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def test_labels_clicked_in_the_browser_are_saved_and_survive_a_reload(run_copy, browser):
    lab = open_labelling(run_copy)
    s, maps = lab.labeller, lab.regions.maps
    server, _ = start_in_thread(lab)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(server.url)
        page.wait_for_selector("body[data-ready='1']")
        total = len(s.region_ids)
        assert page.inner_text("#counter") == f"0 of {total} regions labelled"
        box = page.locator("#canvas").bounding_box()
        scale = box["width"] / maps.shape[2]

        def click(x, y):
            page.mouse.click(box["x"] + (x + 0.5) * scale, box["y"] + (y + 0.5) * scale)

        expected = {t: np.full(maps.shape[1:], NOT_LABELLED, np.int16) for t in s.frames}
        clicked = 0
        for i, t in enumerate(s.frames[:2]):
            if i:
                page.keyboard.press("n")
                page.wait_for_function(f"F && F.frame === {t}")
            for j, r in enumerate(np.unique(s.region_map(t)[s.region_map(t) >= 0])):
                value = (3 * j + i) % 9  # a number key (1..9) or a palette click, alternately
                if j % 2:
                    page.keyboard.press(str(value + 1))
                else:
                    page.click(f"#palette li[data-value='{value}']")
                click(*inner_pixel(maps[t] == r))
                clicked += 1
                page.wait_for_function(f"document.getElementById('counter').textContent.startsWith('{clicked} of')")
                expected[t][maps[t] == r] = value
        # a brush stroke (void) across the first frame, then undo: the clicks stay as they were
        page.keyboard.press("b")
        page.keyboard.press("x")
        page.click("#frames li:first-child")
        page.wait_for_function(f"F && F.frame === {s.frames[0]}")
        t0 = s.frames[0]
        y = inner_pixel(maps[t0] == s.region_ids[0])[1]  # a row through a region to label
        page.mouse.move(box["x"] + 0.5 * scale, box["y"] + (y + 0.5) * scale)
        page.mouse.down()
        page.mouse.move(box["x"] + (maps.shape[2] - 0.5) * scale, box["y"] + (y + 0.5) * scale, steps=20)
        page.mouse.up()
        page.wait_for_function("undoStack.length === %d" % (clicked + 1))
        row = lab.store.read(t0)[y]
        assert (row[s.in_step[maps[t0][y]]] == -1).all()  # saved before the answer came back
        page.click("#undo")
        W = maps.shape[2]
        want = ",".join(map(str, expected[t0][y]))
        page.wait_for_function(f"Array.from(F.labels.slice({y * W}, {(y + 1) * W})).join(',') === '{want}'")

        page.reload()
        page.wait_for_selector("body[data-ready='1']")
        assert page.inner_text("#counter") == f"{clicked} of {total} regions labelled"
        shown = np.array(page.evaluate("Array.from(F.labels)"), np.int16).reshape(maps.shape[1:])
        assert np.array_equal(shown, expected[page.evaluate("F.frame")])
    finally:
        page.close()
        server.shutdown()
        server.server_close()
    assert not errors, errors
    for t in s.frames:
        assert np.array_equal(lab.store.read(t), expected[t]), t
