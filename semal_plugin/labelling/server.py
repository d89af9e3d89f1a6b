"""`semal-plugin label`: a local web page for the regions of one labelling step, served by the
standard library's ThreadingHTTPServer; the page (page/) is plain HTML and JavaScript.

HTTP API (JSON; errors are HTTP 400 with {"error": one sentence}, refused requests HTTP 403):

    GET  /api/state                 run, step, the working size (width, height: the labels' and
                                    regions'), the scene's own (image_width, image_height),
                                    classes, frames, counts, the command that goes on once the
                                    step is labelled, and "edits": the prefix of the edit ids
                                    this server gives for the step (the page keeps them per run
                                    and step in localStorage and drops those of an earlier start)
    GET  /api/frame/<t>             {frame, name, regions, labels}: base64 little-endian int32
                                    region ids (-1 outside the step) and int16 labels (-2 not
                                    labelled, -1 void / skip, 0..C-1), row-major [H, W]
    GET  /api/frame/<t>/image.png   the training frame's RGB at the scene's own size (the page
                                    scales the working-size regions over it, nearest neighbour)
    POST /api/label                 {frame, value, region} (one click) or {frame, value, pixels}
                                    (a brush stroke: flat pixel indices y * W + x); optional
                                    "step": refused unless it is the step served now
    POST /api/undo                  {edit}: an edit id a /api/label answer gave
    (both answer {edit, frame, labels, counts})
    POST /api/next-round            {step}: `run --resume` of the run in the background, once step
                                    (the newest) is labelled; /api/state's "round" tells its phase

Who may ask (docs/labelling.md#security): every request must name this machine in its Host
header (an IP address, localhost, the machine's own name or --host's, at the server's port: a DNS-rebinding
page names its own domain); a POST must carry the header X-Semal-Token with the token written into
the page (<meta name="semal-token">, new at every start), and a POST whose Origin is not the page's
own is refused. A page elsewhere can neither read the token nor pass the Origin check.

The server follows the run directory: started without --round, it serves the newest step as soon
as `run --resume` writes one (checked on every /api/state and write). The scene loads in the
background when `lazy`: the address is printed at once and requests wait for the load.

Every change is saved before the answer (semal_plugin.labelling.store): closing the tab or
stopping the server loses nothing.
"""

from __future__ import annotations

import base64
import errno
import ipaddress
import json
import re
import secrets
import shlex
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
_TOKEN_SLOT = b"__SEMAL_TOKEN__"
MAX_BODY = 64 << 20


class Refused(Exception):
    """A request from somewhere other than the page (HTTP 403, one sentence)."""


def check_port(port: int) -> None:
    if not 0 <= port <= 65535:
        raise InputError(f"--port must be 0 (any free port) or a port number up to 65535, got {port}")


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def _split_host(value: str) -> tuple[str, str]:
    """'name:port' or '[v6]:port' -> (name, port); no port -> (name, '')."""
    m = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\](?::(\d*))?|([^:\[\]]*)(?::(\d*))?", value.strip())
    if not m:
        return "", ""
    return (m.group(1), m.group(2) or "") if m.group(1) is not None else (m.group(3), m.group(4) or "")


class RoundRunner:
    """The page's "next round": session.next_round in a background thread, one at a time."""

    def __init__(self, path):
        self.path = path
        self.running, self.phase, self.error, self.step, self.finished = False, None, None, None, False
        self._lock = threading.Lock()

    def start(self, step: int) -> None:
        with self._lock:
            if self.running:
                raise InputError("a round is running already: its progress shows on the page")
            self.running, self.phase, self.error, self.step, self.finished = True, "starting", None, step, False
        threading.Thread(target=self._run, name="next-round", daemon=True).start()

    def _report(self, phase: str) -> None:
        self.phase = phase

    def _run(self) -> None:
        from .session import next_round

        try:
            next_round(self.path, self._report)
            self.phase, self.finished = "done", True
        except InputError as e:
            self.error = str(e)
        except Exception as e:  # shown on the page; the server goes on serving
            self.error = f"the round stopped: {type(e).__name__}: {e}"
        finally:
            self.running = False

    def state(self) -> dict:
        """running, phase, error, finished, and step: the labelling step the round was started for."""
        return {"running": self.running, "phase": self.phase, "error": self.error, "finished": self.finished, "step": self.step}


class LabelServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, lab: Labelling, host: str = "127.0.0.1", port: int = 8765, *, follow: bool = False, lazy: bool = False):
        """`follow`: serve the newest step once `run --resume` writes one (the CLI without
        --round); `lazy`: load the scene in the background after the port opens (load_error
        then holds what went wrong, and the server shuts itself down)."""
        self.lab = lab
        self.follow = follow
        self.token = secrets.token_urlsafe(24)
        self.load_error: InputError | None = None
        self._ready = threading.Event()
        self._switch = threading.Lock()
        self._known_steps = len(lab.store.steps())
        self._images: dict[int, bytes] = {}
        self._open: set[socket.socket] = set()  # connections being served (a browser keeps them alive)
        self.runner = RoundRunner(lab.run.path)
        check_port(port)
        if ":" in host:
            self.address_family = socket.AF_INET6
        try:
            super().__init__((host, port), _Handler)
        except OSError as e:
            what = "pass another --port (0 = any free port)" if e.errno == errno.EADDRINUSE else "pass another --host"
            raise InputError(f"cannot serve on {host}:{port} ({e.strerror or e}): {what}") from None
        self._names = {"localhost", host.lower()} | {n.lower() for n in (socket.gethostname(), socket.getfqdn()) if n}
        lab.store.remove_stale_temporaries()
        if lazy:
            threading.Thread(target=self._load, name="label-load", daemon=True).start()
        else:
            self._load()
            if self.load_error is not None:
                self.server_close()
                raise self.load_error

    def _load(self) -> None:
        try:
            self.lab.labeller  # the scene, the step's regions and frames
        except InputError as e:
            self.load_error = e
            if threading.current_thread().name == "label-load":  # serve_forever returns; the CLI reports it
                threading.Thread(target=self.shutdown, daemon=True).start()
        finally:
            self._ready.set()

    def process_request(self, request, client_address) -> None:
        self._open.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request) -> None:
        self._open.discard(request)
        super().shutdown_request(request)

    def server_close(self) -> None:
        """Also ends the connections a browser keeps alive: after this nothing is answered, as
        when the process ends (an in-process server, e.g. a script's or a test's, restarted)."""
        super().server_close()
        for sock in list(self._open):
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"

    @property
    def labeller(self):
        return self.current().labeller

    def current(self) -> Labelling:
        """The step served now: with `follow`, the newest once a step newer than those there at
        the start appears (a step that fails to open is left for the next look)."""
        self._ready.wait()
        if self.load_error is not None:
            raise self.load_error
        if self.follow:
            with self._switch:
                steps = self.lab.store.steps()
                if len(steps) > self._known_steps and steps[-1] != self.lab.step:
                    try:
                        lab = self.lab.at_step(steps[-1])
                        lab.labeller
                    except InputError:
                        return self.lab
                    self.lab, self._known_steps = lab, len(steps)
        return self.lab

    # who may ask
    def check_host(self, value: str | None) -> None:
        """Refused unless the Host header names this machine at the server's port."""
        name, port = _split_host(value or "")
        try:
            ipaddress.ip_address(name)
            is_ip = True
        except ValueError:
            is_ip = False
        if not (is_ip or name.lower() in self._names) or port != str(self.server_address[1]):
            raise Refused(f"refused: the request's Host header {value!r} does not name this machine at port {self.server_address[1]} "
                          f"(open {self.url})")

    def check_write(self, origin: str | None, host: str | None, token: str | None) -> None:
        """Refused unless a POST comes from the page: the page's token, and its own Origin when
        one is sent (browsers send it on every cross-origin POST)."""
        if origin is not None and origin.lower() != f"http://{host}".lower():
            raise Refused(f"refused: a write from another origin ({origin}); only the labelling page at {self.url} may change labels")
        if not (token and secrets.compare_digest(token.encode(), self.token.encode())):
            raise Refused(f"refused: a write without this server's page token (reload {self.url}: the server may have restarted)")

    # answers
    def state(self) -> dict:
        lab = self.current()
        s = lab.labeller
        w, h = lab.scene.image_size
        h0, w0 = lab.source_image(s.frames[0]).shape[:2]
        return {
            "run": str(lab.run.path),
            "step": lab.step,
            "steps": lab.store.steps(),
            "rounds": lab.config.rounds,
            "following": self.follow,
            "resume": shlex.join(["semal-plugin", "run", "--resume", str(lab.run.path)]),
            "width": w,
            "height": h,
            "image_width": w0,
            "image_height": h0,
            "classes": lab.classes(),
            "frames": [{"frame": t, "name": lab.frame_names[t]} for t in s.frames],
            "counts": s.counts(),
            "edits": s.edit_prefix,
            "round": self.runner.state(),
        }

    def frame(self, t: int) -> dict:
        lab = self.current()
        t = lab.labeller.check_frame(t)
        return {
            "frame": t,
            "name": lab.frame_names[t],
            "regions": _b64(lab.labeller.region_map(t), "<i4"),
            "labels": _b64(lab.store.read(t), "<i2"),
        }

    def image_png(self, t: int) -> bytes:
        lab = self.current()
        t = lab.labeller.check_frame(t)
        if t not in self._images:
            ok, buf = cv2.imencode(".png", cv2.cvtColor(lab.source_image(t), cv2.COLOR_RGB2BGR))
            self._images[t] = buf.tobytes()
        return self._images[t]

    def change(self, path: str, body: dict) -> dict:
        lab = self.current()
        s = lab.labeller
        if "step" in body and body["step"] != lab.step:
            raise InputError(f"this change is for labelling step {body['step']!r}, but the run is at step {lab.step} now: "
                             "reload the page (nothing was recorded)")
        if self.runner.running:  # the round reads the labels: they stay as they are until it is done
            raise InputError("a round is training on these labels: changes wait until the page shows the next step (nothing was recorded)")
        if path == "/api/next-round":
            if not self.follow:
                raise InputError(f"this server was started with --round {lab.step}: go on with `semal-plugin run --resume {lab.run.path}`")
            waiting = len(lab.store.unlabelled(lab.step))
            if waiting:
                raise InputError(f"{waiting} regions of labelling step {lab.step} are not labelled yet: label them first")
            if lab.step != lab.store.steps()[-1]:
                raise InputError(f"step {lab.step} is not the run's newest (step {lab.store.steps()[-1]}): "
                                 f"go on with `semal-plugin run --resume {lab.run.path}`")
            self.runner.start(lab.step)
            return {"round": self.runner.state()}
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
        return {"edit": edit, "frame": t, "labels": _b64(lab.store.read(t), "<i2"), "counts": s.counts()}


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
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")  # no framing by another page (clickjacking)
        self.end_headers()
        self.wfile.write(data)

    def _json(self, obj, status: int = 200) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _guard(self, answer) -> None:
        try:
            answer()
        except InputError as e:
            self._json({"error": str(e)}, HTTPStatus.BAD_REQUEST)

    def _allowed(self, write: bool) -> bool:
        try:
            self.server.check_host(self.headers.get("Host"))
            if write:
                self.server.check_write(self.headers.get("Origin"), self.headers.get("Host"), self.headers.get("X-Semal-Token"))
        except Refused as e:
            if write:
                self.close_connection = True  # the body stays unread
            self._json({"error": str(e)}, HTTPStatus.FORBIDDEN)
            return False
        return True

    def do_GET(self) -> None:
        if not self._allowed(write=False):
            return
        path = self.path.split("?")[0]
        if path in _PAGE:
            name, ctype = _PAGE[path]
            data = resources.files("semal_plugin.labelling").joinpath("page", name).read_bytes()
            if name == "index.html":
                data = data.replace(_TOKEN_SLOT, self.server.token.encode())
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
        if path not in ("/api/label", "/api/undo", "/api/next-round"):
            self.close_connection = True
            return self._json({"error": f"no such action: {path}"}, HTTPStatus.NOT_FOUND)
        if not self._allowed(write=True):
            return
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


def start_in_thread(lab: Labelling, host: str = "127.0.0.1", port: int = 0, **options) -> tuple[LabelServer, threading.Thread]:
    """A running server (tests and scripts): stop it with server.shutdown(); server.server_close()."""
    server = LabelServer(lab, host, port, **options)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return server, thread
