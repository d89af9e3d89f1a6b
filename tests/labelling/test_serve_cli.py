"""`semal-plugin label --run DIR` as a person starts it: a local server on 127.0.0.1; a change is on
disk before its answer, so killing the server loses nothing and a new one shows it."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from person import decode, get, post

from semal_plugin.labelling.session import open_labelling

SERVE = [sys.executable, "-c", "from semal_plugin.cli.main import main; main()", "label"]


def _start(run):
    env = os.environ | {"PYTHONUNBUFFERED": "1", "COLUMNS": "400"}
    proc = subprocess.Popen([*SERVE, "--run", str(run), "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    line = proc.stdout.readline()
    m = re.search(r"open (http://127\.0\.0\.1:\d+/)", line)
    assert m, line
    return proc, m.group(1), line


def test_killing_the_server_loses_nothing(run_copy):
    lab = open_labelling(run_copy)
    s = lab.labeller
    region = int(s.region_ids[0])
    t = int(lab.regions.frames[region])
    proc, url, line = _start(run_copy)
    try:
        assert f"0 of {len(s.region_ids)} regions labelled" in line
        code, answer = post(url, "api/label", {"frame": t, "region": region, "value": 4})
        assert code == 200 and answer["counts"]["labelled"] == 1
    finally:
        proc.kill()  # no clean shutdown
        proc.wait()
    assert (lab.store.read(t)[lab.regions.maps[t] == region] == 4).all()
    proc, url, _ = _start(run_copy)
    try:
        assert get(url, "api/state")["counts"]["labelled"] == 1
        labels = decode(get(url, f"api/frame/{t}")["labels"], "<i2", lab.regions.maps.shape[1:])
        assert (labels[lab.regions.maps[t] == region] == 4).all()
    finally:
        proc.kill()
        proc.wait()
