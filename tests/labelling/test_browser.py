"""The labelling page in a real browser (Debian's chromium driven by playwright): label by clicks,
a brush stroke and undo, reload, and the saved label maps are exactly what was clicked; a click
ends a pending digit, keys work after the brush slider, a one-move drag paints its whole segment,
"find" walks the unlabelled regions and centres them when zoomed, clicks and strokes at 4x zoom and
after a pan land on their pixel, the image is the scene's own under working-size labels, the page
fits 1280x800 and 800x600 without scrolling, the choice and the undo list survive a reload, and
the page follows the run to its next step (docs/labelling.md#the-labelling-page)."""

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

    def make(run=None, **options):
        pages.append(Page(browser, open_labelling(run or run_copy), **options))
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


def _regions_of(lab, t):
    m = lab.labeller.region_map(t)
    return [int(r) for r in np.unique(m[m >= 0])]


def _canvas_rgb(page, box, sx, sy):
    """The canvas's colour at screen point (sx, sy) (device pixel ratio 1)."""
    return np.array(page.evaluate(f"Array.from(ctx.getImageData({int(sx - box['x'])}, {int(sy - box['y'])}, 1, 1).data)")[:3])


def test_clicks_and_strokes_land_on_their_pixel_at_4x_zoom_and_after_a_pan(served_page, dense_copy):
    """The wheel zooms about the cursor: the image point under it stays, every other point moves 4x
    as far from it; so a click at a point computed from that alone must record that pixel's region
    (labels at 32x24 over the scene's 64x48 image). A drag moves the image with the mouse."""
    p = served_page(dense_copy)
    lab, page, maps = p.lab, p.page, p.maps
    s = lab.labeller
    t = max(s.frames, key=lambda f: len(_regions_of(lab, f)))
    rmap = s.region_map(t)
    ids = _regions_of(lab, t)
    a = max(ids, key=lambda r: (rmap == r).sum())
    ax, ay = inner_pixel(rmap == a)
    page.click(f"#frames li[data-frame='{t}']")
    page.wait_for_function(f"F.frame === {t}")
    anchor = p.at(ax, ay)  # the screen point of a's pixel centre at the whole frame
    page.mouse.move(*anchor)
    page.mouse.wheel(0, -400)  # four notches: 2^(4/2) = 4x
    page.wait_for_function("canvas.dataset.zoom === '4'")

    def at4(x, y):
        return anchor[0] + (x - ax) * 4 * p.scale, anchor[1] + (y - ay) * 4 * p.scale

    def inside(pt, margin=2 * p.scale):  # half a pixel at 4x from the canvas's edge
        return p.box["x"] + margin < pt[0] < p.box["x"] + p.box["width"] - margin and \
            p.box["y"] + margin < pt[1] < p.box["y"] + p.box["height"] - margin

    ys, xs = np.nonzero(rmap >= 0)
    near = sorted((abs(x - ax) + abs(y - ay), int(x), int(y)) for x, y in zip(xs, ys) if inside(at4(x, y)))
    page.keyboard.press("3")
    page.mouse.click(*anchor)  # under the cursor: still a
    p.wait_labelled(1)
    bx, by = next((x, y) for _, x, y in near if rmap[y, x] != a)  # the nearest pixel of another region
    b = int(rmap[by, bx])
    before = _canvas_rgb(page, p.box, *at4(bx, by))
    page.keyboard.press("5")
    page.mouse.click(*at4(bx, by))
    p.wait_labelled(2)
    labels = lab.store.read(t)
    assert (labels[rmap == a] == 2).all() and (labels[rmap == b] == 4).all()
    assert ((labels == 2) | (labels == 4)).sum() == (rmap == a).sum() + (rmap == b).sum()  # nothing else
    colour = np.array(page.evaluate("S.classes[4].colour"))
    after = _canvas_rgb(page, p.box, *at4(bx, by))
    assert np.abs(after - colour).sum() < np.abs(before - colour).sum()  # drawn where it was clicked

    # a one-pixel brush dab at 4x paints exactly the pixel under it
    cx, cy = near[1][1:]  # the step's pixel nearest a's, a's own excepted
    page.keyboard.press("b")
    for _ in range(12):
        page.keyboard.press("[")
    page.keyboard.press("7")
    page.mouse.click(*at4(cx, cy))
    page.wait_for_function("undoStack.length === 3")
    assert np.argwhere(lab.store.read(t) == 6).tolist() == [[cy, cx]]
    page.keyboard.press("b")

    # a middle-button drag from the canvas's centre by (centre - d's point) brings d to the centre
    d = max((r for r in ids if r not in (a, b)), key=lambda r: np.hypot(*np.subtract(inner_pixel(rmap == r), (ax, ay))))
    dx, dy = inner_pixel(rmap == d)
    centre = (p.box["x"] + p.box["width"] / 2, p.box["y"] + p.box["height"] / 2)
    goal = at4(dx, dy)
    page.mouse.move(*centre)
    page.mouse.down(button="middle")
    page.mouse.move(2 * centre[0] - goal[0], 2 * centre[1] - goal[1], steps=4)
    page.mouse.up(button="middle")
    page.keyboard.press("8")
    page.mouse.click(*centre)
    p.wait_labelled(3)
    assert (lab.store.read(t)[rmap == d] == 7).all()
    page.keyboard.press("r")
    assert page.evaluate("canvas.dataset.zoom") == "1"


def test_find_centres_the_next_region_in_the_zoomed_view_and_flashes_it(served_page, dense_copy):
    p = served_page(dense_copy)
    lab, page, maps = p.lab, p.page, p.maps
    t = lab.labeller.frames[0]
    page.keyboard.press("+")
    page.keyboard.press("+")  # the cursor is not on the canvas: about the view's centre
    assert page.evaluate("canvas.dataset.zoom") == "4"
    centre = (p.box["x"] + p.box["width"] / 2, p.box["y"] + p.box["height"] / 2)
    for k in range(3):
        page.keyboard.press("f")
        r = int(page.evaluate("Number(canvas.dataset.found)"))
        assert page.evaluate("flash !== null")
        page.keyboard.press(str(k + 2))
        page.mouse.click(*centre)  # the view's centre is the found region
        p.wait_labelled(k + 1)
        assert (lab.store.read(t)[maps[t] == r] == k + 1).all(), k
    assert page.evaluate("canvas.dataset.zoom") == "4"


def test_the_page_fits_a_laptop_screen(run_copy, browser):
    """No page scroll at 1280x800 or 800x600: the canvas and the header in sight, the side panel
    scrolls on its own to the class list and the help."""
    server, _ = start_in_thread(open_labelling(run_copy))
    try:
        for width, height in [(1280, 800), (800, 600)]:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(server.url)
            page.wait_for_selector("body[data-ready='1']")
            size = page.evaluate("[document.documentElement.scrollWidth, document.documentElement.scrollHeight]")
            assert size[0] <= width and size[1] <= height, (width, height, size)

            def in_view(selector):
                b = page.locator(selector).bounding_box()
                return b["x"] >= 0 and b["y"] >= 0 and b["x"] + b["width"] <= width + 0.5 and b["y"] + b["height"] <= height + 0.5

            for selector in ("header", "#canvas", "aside", "#palette li:first-child", "#undo", "#zoom-in"):
                assert in_view(selector), (width, height, selector)
            for selector in ("#palette li:last-child", "#help p", "#help dd:last-child"):  # the panel scrolls to them
                page.locator(selector).scroll_into_view_if_needed()
                assert in_view(selector) and page.evaluate("[window.scrollX, window.scrollY]") == [0, 0], (width, height, selector)
            assert page.evaluate("document.querySelector('aside').scrollTop") > 0
            page.close()
    finally:
        server.shutdown()
        server.server_close()


def test_undo_survives_a_reload(served_page):
    p = served_page()
    lab, page, maps = p.lab, p.page, p.maps
    t, a, b = _two_regions(lab)
    page.keyboard.press("3")
    p.click(*inner_pixel(maps[t] == a))
    p.wait_labelled(1)
    page.keyboard.press("5")
    p.click(*inner_pixel(maps[t] == a))  # a again: 3 -> 5
    p.click(*inner_pixel(maps[t] == b))
    p.wait_labelled(2)
    assert (lab.store.read(t)[maps[t] == a] == 4).all()
    p.open(reload=True)
    assert page.evaluate("undoStack.length") == 3 and page.inner_text("#undo") == "undo (3)"
    page.keyboard.press("z")  # b's click
    p.wait_labelled(1)
    page.keyboard.press("z")  # a back to the class before: 3
    page.wait_for_function("undoStack.length === 1")
    page.wait_for_function(f"F.labels[{int(np.flatnonzero((maps[t] == a).ravel())[0])}] === 2")
    labels = lab.store.read(t)
    assert (labels[maps[t] == a] == 2).all() and (labels[maps[t] == b] == NOT_LABELLED).all()
    p.open(reload=True)
    page.keyboard.press("z")
    p.wait_labelled(0)
    assert (lab.store.read(t)[maps[t] == a] == NOT_LABELLED).all()
    assert page.evaluate("undoStack.length") == 0
    # a server started anew (same address) cannot undo what the old one did: the page drops those
    p.click(*inner_pixel(maps[t] == b))
    page.wait_for_function("undoStack.length === 1")
    port = p.server.server_address[1]
    p.server.shutdown()
    p.server.server_close()
    p.server, _ = start_in_thread(open_labelling(lab.run.path), port=port)
    p.open(reload=True)
    assert page.evaluate("undoStack.length") == 0 and page.inner_text("#counter").startswith("1 of")


def test_the_image_is_the_scenes_own_with_the_labels_scaled_over_it(served_page, dense_copy):
    """The run labels at 32x24; the page shows the scene's 64x48 RGB, exactly as the scene loads
    (lossless PNG), with the regions scaled over it; `h` leaves the bare image, `d` the veil."""
    import base64
    import urllib.request

    from semal_plugin.loop.config import source_scene

    p = served_page(dense_copy)
    lab, page = p.lab, p.page
    t = lab.labeller.frames[0]
    source = source_scene(lab.run.read_config())
    want = source.images[source.train_ids[t]]
    assert want.shape[:2] == (48, 64) and lab.regions.maps.shape[1:] == (24, 32)
    png = urllib.request.urlopen(p.server.url + f"api/frame/{t}/image.png").read()
    served = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(served, want)
    assert page.evaluate("[F.img.naturalWidth, F.img.naturalHeight, W, H]") == [64, 48, 32, 24]

    def canvas():
        url = page.evaluate("canvas.toDataURL('image/png')")
        a = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",")[1]), np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(a, cv2.COLOR_BGR2RGB).astype(int)

    page.keyboard.press("h")  # the bare image
    shown = canvas()
    size = shown.shape[1::-1]
    from_source = np.abs(shown - cv2.resize(want, size, interpolation=cv2.INTER_NEAREST)).mean()
    from_working = np.abs(shown - cv2.resize(lab.image(t), size, interpolation=cv2.INTER_NEAREST)).mean()
    assert from_source < 2 and from_working > 2 * from_source, (from_source, from_working)
    page.keyboard.press("h")
    outside = np.argwhere(lab.labeller.region_map(t) < 0)[0]  # a pixel outside the step's regions
    y, x = ((outside + 0.5) * p.scale).astype(int)
    veiled = canvas()[y, x]
    page.keyboard.press("d")
    clear = canvas()[y, x]
    assert np.array_equal(clear, shown[y, x]) and veiled.sum() < clear.sum()
    assert veiled.sum() > 0.7 * clear.sum()  # a light veil: the context stays readable
