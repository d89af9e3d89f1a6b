"""The label server under requests no page sends: each is answered with an error, the connection
and the server stay usable, and nothing is recorded. Writes from anywhere but the page (another
origin, another Host, no token) are refused (docs/labelling.md#security)."""

from __future__ import annotations

import http.client
import json

import pytest
from person import get, page_token, post

from semal_plugin.errors import InputError
from semal_plugin.labelling.server import LabelServer, start_in_thread
from semal_plugin.labelling.session import open_labelling


@pytest.fixture
def served(run_copy):
    lab = open_labelling(run_copy)
    server, thread = start_in_thread(lab)
    yield lab, server
    server.shutdown()
    server.server_close()


def _raw(server, method: str, path: str, body: bytes = b"", headers: dict | None = None, token: bool = True):
    """One real HTTP request; Host as http.client sends it unless `headers` names one; the page's
    token on POSTs unless `token` is False."""
    host, port = server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=30)
    headers = dict(headers or {})
    conn.putrequest(method, path, skip_host="Host" in headers)
    if token and method == "POST":
        headers.setdefault("X-Semal-Token", page_token(server.url))
    for k, v in headers.items():
        conn.putheader(k, v)
    conn.endheaders(body)
    r = conn.getresponse()
    return r.status, json.loads(r.read())


def test_frame_id_of_thousands_of_digits(served):
    lab, server = served
    status, answer = _raw(server, "GET", "/api/frame/" + "9" * 5000)
    assert status == 404 and "no such page" in answer["error"]
    assert get(server.url, "api/state")["step"] == 0


@pytest.mark.parametrize("length", ["abc", "-5", "1" * 40])
def test_content_length_that_is_not_a_size(served, length):
    lab, server = served
    status, answer = _raw(server, "POST", "/api/label", b"{}", {"Content-Length": length})
    assert status == 400 and "Content-Length" in answer["error"]
    assert get(server.url, "api/state")["counts"]["labelled"] == 0


def test_deeply_nested_json(served):
    lab, server = served
    body = b"[" * 100_000 + b"]" * 100_000
    status, answer = _raw(server, "POST", "/api/label", body, {"Content-Length": str(len(body))})
    assert status == 400 and "nested too deeply" in answer["error"]
    code, _ = post(server.url, "api/label", {"frame": 0, "region": -1, "value": 1})
    assert code == 400  # the server still answers label requests


@pytest.mark.parametrize("port", [70000, -1])
def test_port_out_of_range(run_copy, port):
    with pytest.raises(InputError, match="--port must be 0"):
        LabelServer(open_labelling(run_copy), port=port)


def test_stale_temporary_files_are_removed_at_start(run_copy):
    lab = open_labelling(run_copy)
    lab.store.dir.mkdir(parents=True, exist_ok=True)
    stale = lab.store.dir / ".frame_1.k3j2h1.tmp.npy"
    stale.write_bytes(b"half a file")
    kept = lab.store.dir / "notes.txt"
    kept.write_text("mine")
    server, _ = start_in_thread(lab)
    server.shutdown()
    server.server_close()
    assert not stale.exists() and kept.read_text() == "mine"


def _labels(lab) -> dict:
    return {p.name: p.read_bytes() for p in sorted(lab.store.dir.glob("frame_*.npy"))} if lab.store.dir.is_dir() else {}


def _click(lab) -> tuple[bytes, int, int]:
    """A valid click on the step's first region, as the page would send it."""
    region = int(lab.labeller.region_ids[0])
    t = int(lab.regions.frames[region])
    return json.dumps({"frame": t, "region": region, "value": 3, "step": 0}).encode(), t, region


@pytest.mark.parametrize("name, headers, token", [
    ("foreign Origin", {"Origin": "http://evil.example"}, True),
    ("foreign Origin, same port", {"Origin": "http://evil.example:{port}"}, True),
    ("opaque Origin", {"Origin": "null"}, True),
    ("foreign Host (DNS rebinding)", {"Host": "evil.example:{port}", "Origin": "http://evil.example:{port}"}, True),
    ("foreign Host, no Origin", {"Host": "evil.example:{port}"}, True),
    ("Host at another port", {"Host": "127.0.0.1:1"}, True),
    ("no token", {}, False),
    ("wrong token", {"X-Semal-Token": "guess"}, False),
])
def test_a_write_from_anywhere_but_the_page_is_refused_and_changes_nothing(served, name, headers, token):
    lab, server = served
    port = server.server_address[1]
    headers = {k: v.format(port=port) for k, v in headers.items()}
    body, t, region = _click(lab)
    before = _labels(lab)
    status, answer = _raw(server, "POST", "/api/label", body, headers | {"Content-Length": str(len(body))}, token=token)
    assert status == 403 and answer["error"].startswith("refused:"), (name, answer)
    assert _labels(lab) == before
    assert get(server.url, "api/state")["counts"]["labelled"] == 0
    # the same click from the page (its Origin, its Host, its token) is recorded
    same = {"Origin": f"http://127.0.0.1:{port}", "Content-Length": str(len(body))}
    assert _raw(server, "POST", "/api/label", body, same)[0] == 200
    assert (lab.store.read(t)[lab.regions.maps[t] == region] == 3).all()


def test_a_page_asked_for_under_a_foreign_host_is_refused_without_the_token(served):
    lab, server = served
    port = server.server_address[1]
    for path in ("/", "/api/state", f"/api/frame/{lab.labeller.frames[0]}"):
        status, answer = _raw(server, "GET", path, headers={"Host": f"evil.example:{port}"})
        assert status == 403 and "does not name this machine" in answer["error"]
        assert server.token not in json.dumps(answer)
    assert get(server.url, "api/state")["step"] == 0  # the server's own address still answers
    for host in (f"localhost:{port}", f"[::1]:{port}"):
        assert server.check_host(host) is None


def test_a_write_for_another_step_is_refused(served):
    lab, server = served
    body, t, region = _click(lab)
    code, answer = post(server.url, "api/label", json.loads(body) | {"step": 1})
    assert code == 400 and "reload the page" in answer["error"]
    assert _labels(lab) == {}


def test_the_next_round_waits_for_every_label_and_for_the_page(run_copy):
    lab = open_labelling(run_copy)
    server, _ = start_in_thread(lab, follow=True)
    try:
        code, answer = post(server.url, "api/next-round", {"step": 0})
        assert code == 400 and f"{len(lab.labeller.region_ids)} regions of labelling step 0 are not labelled yet" in answer["error"]
        body = b'{"step": 0}'
        status, answer = _raw(server, "POST", "/api/next-round", body, {"Origin": "http://evil.example", "Content-Length": str(len(body))})
        assert status == 403
        assert not (run_copy / "rounds").exists() and not server.runner.running
    finally:
        server.shutdown()
        server.server_close()
