"""The label store and the page's HTTP API: clicks take whole regions, brush strokes only pixels of
the step, undo puts back only what is still its own, two tabs (or two servers) on one run never
lose each other's changes, and bad requests are one sentence without a change."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from person import decode, get, post

from semal_plugin.errors import InputError
from semal_plugin.labelling.server import start_in_thread
from semal_plugin.labelling.session import open_labelling
from semal_plugin.loop.oracle import NOT_LABELLED


def _two_regions_on_one_frame(lab):
    s = lab.labeller
    frames = lab.regions.frames[s.region_ids]
    t = next(int(f) for f in frames if (frames == f).sum() >= 2)
    a, b = (int(r) for r in s.region_ids[frames == t][:2])
    return t, a, b


def test_a_click_labels_a_whole_region_and_a_brush_only_the_steps_pixels(run_copy):
    lab = open_labelling(run_copy)
    s, maps = lab.labeller, lab.regions.maps
    t, a, b = _two_regions_on_one_frame(lab)
    s.label_region(t, a, 3)
    labels = lab.store.read(t)
    assert (labels[maps[t] == a] == 3).all() and (labels[maps[t] != a] == NOT_LABELLED).all()
    # a stroke over the whole frame changes only pixels of the step's regions
    s.paint(t, list(range(maps[t].size)), -1)
    labels = lab.store.read(t)
    in_step = s.in_step[maps[t]]
    assert (labels[in_step] == -1).all() and (labels[~in_step] == NOT_LABELLED).all()
    assert s.frame_counts(t)[0] == s.frame_counts(t)[1]


def test_undo_keeps_what_another_tab_changed_since(run_copy):
    tab1 = open_labelling(run_copy).labeller
    tab2 = open_labelling(run_copy).labeller  # another server (or tab) on the same run
    lab = open_labelling(run_copy)
    t, a, b = _two_regions_on_one_frame(lab)
    maps = lab.regions.maps[t]
    e1 = tab1.label_region(t, a, 1)
    half = np.flatnonzero(maps.ravel() == a)[::2].tolist()
    tab2.paint(t, half, 4)  # the other tab repaints half of region a
    tab2.label_region(t, b, 5)
    tab1.undo(e1)
    labels = lab.store.read(t).ravel()
    region_a = np.flatnonzero(maps.ravel() == a)
    assert (labels[half] == 4).all()
    assert (labels[np.setdiff1d(region_a, half)] == NOT_LABELLED).all()
    assert (labels[maps.ravel() == b] == 5).all()
    with pytest.raises(InputError, match="nothing to undo"):
        tab1.undo(e1)


def test_concurrent_requests_from_many_tabs_lose_nothing(run_copy):
    lab = open_labelling(run_copy)
    server, _ = start_in_thread(lab)
    try:
        s = lab.labeller
        jobs = [(int(lab.regions.frames[r]), int(r), int(r) % lab.scene.num_classes) for r in s.region_ids]
        answers = []
        threads = [threading.Thread(target=lambda j=j: answers.append(post(server.url, "api/label",
                   {"frame": j[0], "region": j[1], "value": j[2]})[0])) for j in jobs * 3]  # fmt: skip
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        assert answers == [200] * len(threads)
        state = get(server.url, "api/state")
        assert state["counts"]["labelled"] == state["counts"]["total"] == len(jobs)
        for t, r, v in jobs:
            labels = decode(get(server.url, f"api/frame/{t}")["labels"], "<i2", lab.regions.maps.shape[1:])
            assert (labels[lab.regions.maps[t] == r] == v).all()
    finally:
        server.shutdown()
        server.server_close()


def test_bad_requests_are_one_sentence_and_change_nothing(run_copy):
    lab = open_labelling(run_copy)
    s = lab.labeller
    t, a, _ = _two_regions_on_one_frame(lab)
    outside = int(next(r for r in np.unique(lab.regions.maps[t]) if not s.in_step[r]))
    other_frame = next(f for f in range(lab.regions.maps.shape[0]) if f not in s.frames)
    server, _ = start_in_thread(lab)
    try:
        cases = [
            ({"frame": t, "region": outside, "value": 1}, "is not one of the regions to label"),
            ({"frame": t, "region": a, "value": lab.scene.num_classes}, "is not in the list"),
            ({"frame": t, "region": a, "value": -2}, "is not in the list"),
            ({"frame": t, "region": a, "value": "wall"}, "is not in the list"),
            ({"frame": other_frame, "region": a, "value": 1}, "has no regions to label in step 0"),
            ({"frame": t, "pixels": [0, -5], "value": 1}, "pixel indices"),
            ({"frame": t, "value": 1}, "names a region"),
        ]
        for body, expect in cases:
            code, answer = post(server.url, "api/label", body)
            assert code == 400 and expect in answer["error"] and "\n" not in answer["error"], (body, answer)
        code, answer = post(server.url, "api/undo", {"edit": "nope"})
        assert code == 400 and "nothing to undo" in answer["error"]
    finally:
        server.shutdown()
        server.server_close()
    assert not any((run_copy / "labels").glob("frame_*.npy"))


def test_the_default_step_is_the_latest_not_fully_labelled(run_copy):
    lab = open_labelling(run_copy)
    s = lab.labeller
    for r in s.region_ids:
        s.label_region(int(lab.regions.frames[r]), int(r), 0)
    with pytest.raises(InputError, match="at no labelling step"):
        open_labelling(run_copy)
    with pytest.raises(InputError, match="there is no labelling step 3"):
        open_labelling(run_copy, 3)
    assert open_labelling(run_copy, 0).step == 0  # corrections stay possible


def test_the_page_is_served_from_the_package(run_copy):
    import urllib.request

    server, _ = start_in_thread(open_labelling(run_copy))
    try:
        html = urllib.request.urlopen(server.url).read().decode()
        js = urllib.request.urlopen(server.url + "label.js").read().decode()
        png = urllib.request.urlopen(server.url + f"api/frame/{server.labeller.frames[0]}/image.png").read()
    finally:
        server.shutdown()
        server.server_close()
    assert '<script src="/label.js">' in html and 'id="counter"' in html
    assert "/api/label" in js and png[:8] == b"\x89PNG\r\n\x1a\n"
