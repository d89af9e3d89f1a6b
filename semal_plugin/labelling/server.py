"""`semal-plugin label`: a local web page for the regions of one labelling step, served by the
standard library's ThreadingHTTPServer; the page (page/) is plain HTML and JavaScript.

HTTP API (JSON; errors are HTTP 400 with {"error": one sentence}):

    GET  /api/state                 run, step, image size, classes, frames, counts
    GET  /api/frame/<t>             {frame, name, regions, labels}: base64 little-endian int32
                                    region ids (-1 outside the step) and int16 labels (-2 not
                                    labelled, -1 void / skip, 0..C-1), row-major [H, W]
    GET  /api/frame/<t>/image.png   the training frame at the run's working size
    POST /api/label                 {frame, value, region} (one click) or {frame, value, pixels}
                                    (a brush stroke: flat pixel indices y * W + x)
    POST /api/undo                  {edit}: an edit id a /api/label answer gave
    (both answer {edit, frame, labels, counts})

Every change is saved before the answer (semal_plugin.labelling.store): closing the tab or
stopping the server loses nothing.
"""

from __future__ import annotations

import base64
import errno
import json
import re
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import cv2
import numpy as np

from ..errors import InputError
from .session import Labelling

_PAGE = {"/": ("index.html", "text/html"), "/label.js": ("label.js", "text/javascript"), "/label.css": ("label.css", "text/css")}
_FRAME = re.compile(r"/api/frame/(\d{1,9})(/image\.png)?")  # 9 digits: more than any frame count
MAX_BODY = 64 << 20


def check_port(port: int) -> None:
    if not 0 <= port <= 65535:
        raise InputError(f"--port must be 0 (any free port) or a port number up to 65535, got {port}")


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


class LabelServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, lab: Labelling, host: str = "127.0.0.1", port: int = 8765):
        self.lab = lab
        self.labeller = lab.labeller  # loads the scene and checks the step before the port opens
        self._images: dict[int, bytes] = {}
        check_port(port)
        if ":" in host:
            self.address_family = socket.AF_INET6
        try:
            super().__init__((host, port), _Handler)
        except OSError as e:
            what = "pass another --port (0 = any free port)" if e.errno == errno.EADDRINUSE else "pass another --host"
            raise InputError(f"cannot serve on {host}:{port} ({e.strerror or e}): {what}") from None
        lab.store.remove_stale_temporaries()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"

    # answers
    def state(self) -> dict:
        lab, s = self.lab, self.labeller
        w, h = lab.scene.image_size
        return {
            "run": str(lab.run.path),
            "step": lab.step,
            "steps": lab.store.steps(),
            "width": w,
            "height": h,
            "classes": lab.classes(),
            "frames": [{"frame": t, "name": lab.frame_names[t]} for t in s.frames],
            "counts": s.counts(),
        }

    def frame(self, t: int) -> dict:
        t = self.labeller.check_frame(t)
        return {
            "frame": t,
            "name": self.lab.frame_names[t],
            "regions": _b64(self.labeller.region_map(t), "<i4"),
            "labels": _b64(self.lab.store.read(t), "<i2"),
        }

    def image_png(self, t: int) -> bytes:
        t = self.labeller.check_frame(t)
        if t not in self._images:
            ok, buf = cv2.imencode(".png", cv2.cvtColor(self.lab.image(t), cv2.COLOR_RGB2BGR))
            self._images[t] = buf.tobytes()
        return self._images[t]

    def change(self, path: str, body: dict) -> dict:
        s = self.labeller
        if path == "/api/undo":
            edit, t = None, s.undo(body.get("edit"))
        elif "region" in body:
            edit = s.label_region(body.get("frame"), body["region"], body.get("value"))
            t = body["frame"]
        elif "pixels" in body:
            edit = s.paint(body.get("frame"), body["pixels"], body.get("value"))
            t = body["frame"]
        else:
            raise InputError("a label request names a region (one click) or pixels (a brush stroke)")
        return {"edit": edit, "frame": t, "labels": _b64(self.lab.store.read(t), "<i2"), "counts": s.counts()}


class _Handler(BaseHTTPRequestHandler):
    server: LabelServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args) -> None:  # quiet: the terminal shows only the URL
        pass

    def _send(self, status: int, data: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(data)

    def _json(self, obj, status: int = 200) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _guard(self, answer) -> None:
        try:
            answer()
        except InputError as e:
            self._json({"error": str(e)}, HTTPStatus.BAD_REQUEST)

    def do_GET(self) -> None:
        path = self.path.split("?")[0]
        if path in _PAGE:
            name, ctype = _PAGE[path]
            data = resources.files("semal_plugin.labelling").joinpath("page", name).read_bytes()
            return self._send(200, data, ctype + "; charset=utf-8")
        if path == "/api/state":
            return self._guard(lambda: self._json(self.server.state()))
        m = _FRAME.fullmatch(path)
        if m and m.group(2):
            return self._guard(lambda: self._send(200, self.server.image_png(int(m.group(1))), "image/png"))
        if m:
            return self._guard(lambda: self._json(self.server.frame(int(m.group(1)))))
        self._json({"error": f"no such page: {path}"}, HTTPStatus.NOT_FOUND)

    def do_POST(self) -> None:
        path = self.path.split("?")[0]
        if path not in ("/api/label", "/api/undo"):
            return self._json({"error": f"no such action: {path}"}, HTTPStatus.NOT_FOUND)
        length = self.headers.get("Content-Length") or "0"
        n = int(length) if length.isdigit() and len(length) <= 12 else -1
        if not 0 < n <= MAX_BODY:
            self.close_connection = True  # the body's length is unknown: the rest of the stream cannot be read
            return self._json({"error": "a request needs a JSON body with a Content-Length of at most 64 MiB"}, HTTPStatus.BAD_REQUEST)
        try:
            body = json.loads(self.rfile.read(n))
            if not isinstance(body, dict):
                raise ValueError("not an object")
        except RecursionError:
            return self._json({"error": "the request is not a label request (JSON nested too deeply)"}, HTTPStatus.BAD_REQUEST)
        except ValueError as e:
            return self._json({"error": f"the request is not a JSON object ({e})"}, HTTPStatus.BAD_REQUEST)
        self._guard(lambda: self._json(self.server.change(path, body)))


def start_in_thread(lab: Labelling, host: str = "127.0.0.1", port: int = 0) -> tuple[LabelServer, threading.Thread]:
    """A running server (tests and scripts): stop it with server.shutdown(); server.server_close()."""
    server = LabelServer(lab, host, port)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return server, thread
