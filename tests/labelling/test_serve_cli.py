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


def test_the_address_comes_before_the_scene_loads(run_copy, tiny_scene_dir, tmp_path):
    """The scene loads behind the printed address: a scene that is gone by then is reported after
    the address, as one sentence with exit status 2."""
    import json
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene_dir, scene)
    config = json.loads((run_copy / "config.json").read_text())
    (run_copy / "config.json").write_text(json.dumps(config | {"data_path": str(scene)}))
    shutil.rmtree(scene / "Sequence_1" / "rgb")
    proc, url, line = _start(run_copy)
    try:
        rest, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 2, rest
    assert "0 of" in line and "regions labelled" in line  # counted from the label files, before the scene
    assert len(rest.strip().splitlines()) == 1 and "Traceback" not in rest, rest
    assert str(scene) in rest, rest  # the sentence names the scene
