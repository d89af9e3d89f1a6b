"""A person played by the ground truth: through the page's HTTP API (the real server, port 0) and
through label PNGs (`label import`); the run command of the person runs on the tiny room."""

from __future__ import annotations

import base64
import json
import re
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from semal_plugin.cli.main import main
from semal_plugin.loop.config import working_scene
from semal_plugin.loop.rundir import RunDir


def cli(*args) -> int:
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def run_args(scene, out, *extra, oracle="person"):
    return ["run", "--model", "hash_grid", "--preset", "tiny", "--strategy", "random", "--data", "replica", "--data-path", scene,
            "--superpixels", "20", "--rounds", "2", "--output", out, "--no-progress", "--model-config.steps", "5", "--oracle", oracle, *extra]


def ground_truth(run: Path) -> np.ndarray:
    """[n_train, H, W] the scene's training labels at the run's working size (-1 void)."""
    scene = working_scene(RunDir(run).read_config())
    return scene.labels[scene.train_ids].astype(np.int64)


def get(url: str, path: str):
    return json.loads(urllib.request.urlopen(url + path, timeout=30).read())


def page_token(url: str) -> str:
    """The write token the server put into its page (semal_plugin/labelling/server.py)."""
    html = urllib.request.urlopen(url, timeout=30).read().decode()
    return re.search(r'<meta name="semal-token" content="([^"]+)">', html).group(1)


def post(url: str, path: str, body: dict, token: str | None = None) -> tuple[int, dict]:
    """A write as the page makes it (its token, read from the page unless given)."""
    headers = {"Content-Type": "application/json", "X-Semal-Token": token or page_token(url)}
    req = urllib.request.Request(url + path, data=json.dumps(body).encode(), headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def decode(b64: str, dtype: str, shape) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype).reshape(shape)


def label_through_api(url: str, gt: np.ndarray) -> int:
    """Label every region of the served step as the ground truth says: one click with the
    region's majority class, then brush strokes for its other classes. Returns the requests made."""
    state = get(url, "api/state")
    shape = (state["height"], state["width"])
    n = 0
    for f in state["frames"]:
        t = f["frame"]
        regions = decode(get(url, f"api/frame/{t}")["regions"], "<i4", shape)
        for r in np.unique(regions[regions >= 0]):
            inside = regions == r
            values, counts = np.unique(gt[t][inside], return_counts=True)
            major = int(values[np.argmax(counts)])
            assert post(url, "api/label", {"frame": t, "region": int(r), "value": major})[0] == 200
            n += 1
            for v in values[values != major]:
                pixels = np.flatnonzero(inside & (gt[t] == v)).tolist()
                assert post(url, "api/label", {"frame": t, "pixels": pixels, "value": int(v)})[0] == 200
                n += 1
    return n


def write_label_pngs(export: Path, gt: np.ndarray, folder: Path) -> list[str]:
    """What another tool would hand back for the exported step: value = class + 1, 0 = void."""
    manifest = json.loads((export / "manifest.json").read_text())
    folder.mkdir(parents=True, exist_ok=True)
    for f in manifest["frames"]:
        assert cv2.imwrite(str(folder / f["labels"]), (gt[f["frame"]] + 1).astype(np.uint8))
    return [f["name"] for f in manifest["frames"]]
