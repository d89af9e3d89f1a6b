"""The picture of the labelling page in docs/labelling.md, and its click-to-show latency.

    semal-plugin run --model hash_grid --preset tiny --strategy random --oracle person --output RUN
    python tests/labelling/screenshot.py --run RUN --output docs/labelling.png [--latency 40]

Partly labels the run's step (the first frames whole, the shown frame in part, each region with
its majority class of the scene's labels, as tests/labelling/person.py's ground-truth person),
opens the page in /usr/bin/chromium at 1280x800 and saves it with the cursor over an unlabelled
region. --latency N clicks N regions of another frame and prints the median and the largest time
from the mouse button going down to the page showing the new label (the counter and the canvas
redrawn: a MutationObserver on the counter fires after the click's answer has been drawn).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).parent), str(Path(__file__).parents[1])]  # person.py, tests/extras.py
from person import ground_truth  # noqa: E402
from test_browser import ARGS, CHROMIUM, inner_pixel  # noqa: E402

from semal_plugin.labelling.server import start_in_thread  # noqa: E402
from semal_plugin.labelling.session import open_labelling  # noqa: E402


def majority(gt_frame: np.ndarray, inside: np.ndarray) -> int:
    values, counts = np.unique(gt_frame[inside], return_counts=True)
    return int(values[np.argmax(counts)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--output", type=Path)
    ap.add_argument("--latency", type=int, default=0, help="clicks to time (0: none)")
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    lab = open_labelling(a.run)
    s, maps, gt = lab.labeller, lab.regions.maps, ground_truth(a.run)
    shown = s.frames[0]
    regions = {t: [int(r) for r in np.unique(s.region_map(t)[s.region_map(t) >= 0])] for t in s.frames}
    if a.output:  # frames 1..3 whole, the shown frame's first half
        for t in s.frames[1:4]:
            for r in regions[t]:
                s.label_region(t, r, majority(gt[t], maps[t] == r))
        for r in regions[shown][: len(regions[shown]) // 2]:
            s.label_region(shown, r, majority(gt[shown], maps[shown] == r))
    server, _ = start_in_thread(lab)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(server.url + f"#frame={shown}")
            page.wait_for_selector("body[data-ready='1']")
            box = page.locator("#canvas").bounding_box()
            k = box["width"] / maps.shape[2]
            at = lambda x, y: (box["x"] + (x + 0.5) * k, box["y"] + (y + 0.5) * k)  # noqa: E731
            if a.output:
                page.click("#palette li[data-value='7']")  # a class chosen
                open_region = regions[shown][-1]
                page.mouse.move(*at(*inner_pixel(maps[shown] == open_region)))
                page.wait_for_timeout(300)
                page.screenshot(path=str(a.output))
                print(f"wrote {a.output}: step {lab.step}, frame {lab.frame_names[shown]}, {s.counts()['labelled']} of {s.counts()['total']} regions labelled")
            if a.latency:
                t = next(t for t in s.frames[4:] if len(regions[t]) >= 1)
                page.click(f"#frames li[data-frame='{t}']")
                page.wait_for_function(f"F.frame === {t}")
                page.evaluate("""() => {
                    window.times = []; window.t0 = null;
                    canvas.addEventListener('mousedown', () => { window.t0 = performance.now(); }, { capture: true });
                    new MutationObserver(() => { if (t0 !== null) times.push(performance.now() - t0); window.t0 = null; })
                        .observe(document.getElementById('counter'), { childList: true, characterData: true, subtree: true });
                }""")
                todo = [(t, r) for t in s.frames[4:] for r in regions[t]][: a.latency]
                for i, (t, r) in enumerate(todo):
                    if page.evaluate("F.frame") != t:
                        page.click(f"#frames li[data-frame='{t}']")
                        page.wait_for_function(f"F.frame === {t}")
                    n = page.evaluate("times.length")
                    page.mouse.click(*at(*inner_pixel(maps[t] == r)))
                    page.wait_for_function(f"times.length > {n}")
                times = page.evaluate("times")
                w, h = lab.scene.image_size
                print(f"click to show, {len(times)} clicks, {s.counts()['total']}-region step at {w}x{h}: "
                      f"median {statistics.median(times):.0f} ms, max {max(times):.0f} ms "
                      f"(chromium {browser.version}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')})")
            browser.close()
    finally:
        server.shutdown()
        server.server_close()


if __name__ == "__main__":
    main()
