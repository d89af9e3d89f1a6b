"""The label server under requests no page sends: each is answered with an error, the connection
and the server stay usable, and nothing is recorded."""

from __future__ import annotations

import http.client
import json

import pytest
from person import get, post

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


def _raw(server, method: str, path: str, body: bytes = b"", headers: dict | None = None):
    host, port = server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=30)
    conn.putrequest(method, path)
    for k, v in (headers or {}).items():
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
