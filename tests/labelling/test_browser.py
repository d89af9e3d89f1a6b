"""The labelling page in a real browser (Debian's chromium driven by playwright): label by clicks,
a brush stroke and undo, reload, and the saved label maps are exactly what was clicked; a click
ends a pending digit, keys work after the brush slider, a one-move drag paints its whole segment,
"find" walks the unlabelled regions, the choice survives a reload, and the page follows the run
to its next step (docs/labelling.md#the-labelling-page)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from extras import extra
from person import cli, ground_truth, label_through_api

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


@pytest.fixture(scope="module")
def browser():
    sync_api = extra("label", "playwright.sync_api")  # fails where scripts/setup.sh installed the [label] extra
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


class Page:
    """The page served for `lab` (a fresh browser context: its own localStorage), with clicks in
    the run's pixel coordinates."""

    def __init__(self, browser, lab, **server_options):
        self.lab, self.maps = lab, lab.regions.maps
        self.server, _ = start_in_thread(lab, **server_options)
        self.context = browser.new_context(viewport={"width": 1280, "height": 800})
        self.page = self.context.new_page()
        self.errors = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.open()

    def open(self, reload: bool = False):
        self.page.reload() if reload else self.page.goto(self.server.url)
        self.page.wait_for_selector("body[data-ready='1']")
        self.box = self.page.locator("#canvas").bounding_box()
        self.scale = self.box["width"] / self.maps.shape[2]

    def at(self, x, y):
        return self.box["x"] + (x + 0.5) * self.scale, self.box["y"] + (y + 0.5) * self.scale

    def click(self, x, y):
        self.page.mouse.click(*self.at(x, y))

    def wait_labelled(self, n):
        self.page.wait_for_function(f"document.getElementById('counter').textContent.startsWith('{n} of')")

    def close(self):
        self.context.close()
        self.server.shutdown()
        self.server.server_close()
        assert not self.errors, self.errors


@pytest.fixture
def served_page(run_copy, browser):
    pages = []

    def make(**options):
        pages.append(Page(browser, open_labelling(run_copy), **options))
        return pages[-1]

    yield make
    for p in pages:
        p.close()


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


def _two_regions(lab):
    t = lab.labeller.frames[0]
    ids = np.unique(lab.labeller.region_map(t)[lab.labeller.region_map(t) >= 0])
    return t, int(ids[0]), int(ids[1])


def test_a_click_ends_a_pending_digit_and_the_class_shows_beside_the_cursor(served_page):
    p = served_page()
    lab, page = p.lab, p.page
    classes = page.evaluate("S.classes.map((c) => c.name)")
    assert len(classes) >= 12  # two-digit classes exist, so `1` waits for a second digit
    t, a, b = _two_regions(lab)
    page.keyboard.press("1")
    assert page.inner_text("#chosen .pending").startswith("1_")  # the pending digit is shown
    p.click(*inner_pixel(p.maps[t] == a))  # the click ends it and gives class 1
    page.keyboard.press("2")
    p.click(*inner_pixel(p.maps[t] == b))
    p.wait_labelled(2)
    assert (lab.store.read(t)[p.maps[t] == a] == 0).all() and (lab.store.read(t)[p.maps[t] == b] == 1).all()
    # beside the cursor: the chosen class and what is under it
    page.mouse.move(*p.at(*inner_pixel(p.maps[t] == a)))
    assert page.is_visible("#tag")
    assert page.inner_text("#tag .name") == f"2 {classes[1]}" and page.inner_text("#tag .here") == f"here: 1 {classes[0]}"
    # two digits in time give a two-digit class; a digit after the wait starts anew (0 = void)
    page.keyboard.press("1")
    page.keyboard.press("2")
    assert page.evaluate("value") == 11 and page.inner_text("#chosen .pending") == ""
    page.keyboard.press("1")
    page.wait_for_function("pending === null", timeout=3000)
    page.keyboard.press("0")
    assert page.evaluate("value") == -1


def test_shortcuts_work_after_the_brush_slider(served_page):
    p = served_page()
    page = p.page
    page.click("#brush")  # moves the slider to where it was clicked
    r = page.evaluate("radius()")
    page.keyboard.press("b")
    page.keyboard.press("5")
    assert page.inner_text("#mode") == "mode: brush" and page.evaluate("value") == 4
    page.keyboard.press("[")
    page.keyboard.press("]")
    page.keyboard.press("]")
    assert page.evaluate("radius()") == r + 1


def test_one_fast_move_paints_its_whole_segment_and_the_brush_shows_its_size(served_page):
    p = served_page()
    lab, page, maps = p.lab, p.page, p.maps
    s = lab.labeller
    t = s.frames[0]
    inside = s.in_step[maps[t]]
    y = int(np.argmax(inside.sum(1)))  # the row with most pixels to label
    xs = np.flatnonzero(inside[y])
    x0, x1 = int(xs[0]), int(xs[-1])
    assert x1 - x0 >= 20
    page.keyboard.press("b")
    for _ in range(12):
        page.keyboard.press("[")  # radius 0: one pixel
    page.keyboard.press("3")
    page.mouse.move(*p.at(x0, y))
    ring = page.locator("#ring").bounding_box()
    assert ring["width"] == pytest.approx(p.scale, abs=1)  # 2r+1 pixels across
    page.mouse.down()
    page.mouse.move(*p.at(x1, y), steps=1)  # a single mousemove event
    page.mouse.up()
    page.wait_for_function("undoStack.length === 1")
    labels = lab.store.read(t)
    painted = labels == 2
    assert painted[y, x0:x1 + 1].sum() == inside[y, x0:x1 + 1].sum()  # every pixel to label on the way
    assert painted.sum() == painted[y].sum()  # and no other row


def test_labelled_regions_are_filled_and_find_walks_the_unlabelled_ones(served_page):
    p = served_page()
    lab, page, maps = p.lab, p.page, p.maps
    s = lab.labeller
    t = s.frames[0]
    ids = [int(r) for r in np.unique(s.region_map(t)[s.region_map(t) >= 0])]
    found = []
    for _ in ids:
        page.keyboard.press("f")
        found.append(int(page.evaluate("Number(canvas.dataset.found)")))
    assert sorted(found) == ids and page.evaluate("F.frame") == t  # each once, on this frame
    first = found[0]
    x, y = inner_pixel(maps[t] == first)
    before = page.evaluate(f"Array.from(ctx.getImageData({int((x + .5) * p.scale)}, {int((y + .5) * p.scale)}, 1, 1).data)")
    page.keyboard.press("4")
    p.click(x, y)
    p.wait_labelled(1)
    assert first not in page.evaluate("Array.from(F.open)")
    colour = np.array(page.evaluate("S.classes[3].colour"))
    after = page.evaluate(f"Array.from(ctx.getImageData({int((x + .5) * p.scale)}, {int((y + .5) * p.scale)}, 1, 1).data)")
    assert np.abs(np.array(after[:3]) - colour).sum() < np.abs(np.array(before[:3]) - colour).sum()  # filled with its class
    page.keyboard.press("f")
    assert int(page.evaluate("Number(canvas.dataset.found)")) != first
    # a frame with nothing left: find goes on to the next frame with regions left
    for r in ids[1:]:
        s.label_region(t, r, 0)
    page.evaluate("window.dispatchEvent(new Event('focus'))")
    page.wait_for_function(f"F.open.size === 0 && F.frame === {t}")
    page.keyboard.press("f")
    page.wait_for_function(f"F.frame === {s.frames[1]}")
    assert int(page.evaluate("Number(canvas.dataset.found)")) in set(np.unique(s.region_map(s.frames[1])).tolist())


def test_the_chosen_class_and_brush_radius_survive_a_reload(served_page):
    p = served_page()
    page = p.page
    page.keyboard.press("7")
    page.keyboard.press("]")
    page.keyboard.press("]")
    p.open(reload=True)
    assert page.evaluate("value") == 6 and page.evaluate("radius()") == 3
    assert "7" in page.inner_text("#chosen .name")


def test_the_page_follows_the_run_to_its_next_step(served_page):
    p = served_page(follow=True)
    lab, page = p.lab, p.page
    run = lab.run.path
    label_through_api(p.server.url, ground_truth(run))
    page.evaluate("window.dispatchEvent(new Event('focus'))")
    page.wait_for_selector("#done:not([hidden])")
    assert f"semal-plugin run --resume {run}" in page.inner_text("#done")
    assert cli("run", "--resume", run) == 0  # trains round 0, selects the regions of step 1
    page.wait_for_selector("body[data-step='1']", timeout=15000)  # by itself, no restart, no reload
    p.open(reload=True)
    n = len(np.load(run / "rounds/0/selected.npy"))
    assert page.evaluate("S.step") == 1 and page.inner_text("#counter") == f"0 of {n} regions labelled"
    assert page.is_hidden("#done")


def test_the_next_round_button_gives_the_run_that_resume_gives(run_copy, browser, tmp_path):
    import json
    import shutil

    lab = open_labelling(run_copy)
    s, gt = lab.labeller, ground_truth(run_copy)
    for r in s.region_ids:  # step 0 labelled with each region's majority class
        t = int(lab.regions.frames[r])
        values, counts = np.unique(gt[t][lab.regions.maps[t] == r], return_counts=True)
        s.label_region(t, int(r), int(values[np.argmax(counts)]))
    twin = tmp_path / "twin"
    shutil.copytree(run_copy, twin)

    p = Page(browser, lab, follow=True)  # opened before it was labelled: `label` refuses a labelled run
    try:
        page = p.page
        page.wait_for_selector("#next-round")
        page.evaluate("""window.seen = []; new MutationObserver(() => seen.push(document.getElementById('round-state').textContent))
                         .observe(document.getElementById('round-state'), {childList: true, characterData: true, subtree: true})""")
        page.click("#next-round")
        page.wait_for_selector("body[data-step='1']", timeout=180_000)  # the new step opens by itself
        seen = page.evaluate("seen")
        n = len(np.load(run_copy / "rounds/0/selected.npy"))
        assert page.inner_text("#counter") == f"0 of {n} regions labelled"
    finally:
        p.close()
    assert any(text.endswith("\u2026") for text in seen), seen  # its phase was shown while it ran
    assert p.server.runner.state() | {"phase": None} == {"running": False, "phase": None, "error": None, "finished": True, "step": 0}

    assert cli("run", "--resume", twin) == 0
    for name in ("initial.npy", "rounds/0/selected.npy", "config.json"):
        a, b = (r / name for r in (run_copy, twin))
        assert a.read_bytes() == b.read_bytes(), name
    assert np.array_equal(np.load(run_copy / "pool.npz")["round_of"], np.load(twin / "pool.npz")["round_of"])
    ma, mb = (json.loads((r / "metrics.json").read_text()) for r in (run_copy, twin))
    timings = {"train_seconds", "eval_seconds", "score_seconds", "select_seconds"}
    assert ma["dataset"] == mb["dataset"] | {"path": ma["dataset"]["path"]} or ma["dataset"] == mb["dataset"]
    assert [{k: v for k, v in r.items() if k not in timings} for r in ma["rounds"]] == \
        [{k: v for k, v in r.items() if k not in timings} for r in mb["rounds"]]
