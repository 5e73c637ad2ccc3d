"""Hostile and broken input answers 4xx problem+json (503 for a data folder that refuses a
write), stores nothing, and leaves the service healthy (SQLite and PostgreSQL)."""

from __future__ import annotations

import errno
import io
import json
import pathlib
import socket
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import uvicorn
from PIL import Image, PngImagePlugin

from service.api.app import create_app
from tests.conftest import free_port
from tests.service.helpers import step_body

BIG = 2 * 1024 * 1024  # inflates past PIL's 1 MB limit on text and profile chunks


def png_bytes(size=(64, 48), **save) -> bytes:
    rng = np.random.default_rng(0)
    image = Image.fromarray(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", **save)
    return buffer.getvalue()


def ztxt_png() -> bytes:
    info = PngImagePlugin.PngInfo()
    info.add_text("Comment", "a" * BIG, zip=True)
    return png_bytes(pnginfo=info)


def itxt_png() -> bytes:
    info = PngImagePlugin.PngInfo()
    info.add_itxt("Comment", "b" * BIG, zip=True)
    return png_bytes(pnginfo=info)


def iccp_png() -> bytes:
    return png_bytes(icc_profile=b"\0" * BIG)


def assert_problem(r, status: int | tuple[int, ...]) -> dict:
    statuses = status if isinstance(status, tuple) else (status,)
    assert r.status_code in statuses, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == r.status_code and body["detail"]
    return body


def assert_healthy(client) -> None:
    assert client.get("/healthz").status_code == 200
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis"})
    assert r.status_code == 201, r.text


def new_step(client) -> str:
    trial_id = client.post("/v1/trials", json={"source": "robot", "policy": "sis"}).json()["id"]
    assert client.post(f"/v1/trials/{trial_id}/steps", json=step_body(1, 0.4)).status_code == 201
    return trial_id


def image_posts(client):
    """Every endpoint that takes an image: (name, post(png_bytes) -> response)."""
    trial_id = new_step(client)
    return [
        ("grasp", lambda d: client.post("/v1/grasp", files={"image": ("a.png", d, "image/png")})),
        ("seams", lambda d: client.post("/v1/seams", files={"image": ("a.png", d, "image/png")})),
        (
            "coverage",
            lambda d: client.post("/v1/coverage", files={"image": ("a.png", d, "image/png")}),
        ),
        (
            "garments",
            lambda d: client.post(
                "/v1/garments",
                files={"flat_image": ("a.png", d, "image/png")},
                data={"name": "g", "category": "tshirt"},
            ),
        ),
        (
            "background",
            lambda d: client.post(
                "/v1/cells/c1/background", files={"image": ("a.png", d, "image/png")}
            ),
        ),
        (
            "step images",
            lambda d: client.post(
                f"/v1/trials/{trial_id}/steps/1/images", files={"image": ("a.png", d, "image/png")}
            ),
        ),
    ]


@pytest.mark.parametrize("make_png", [ztxt_png, itxt_png, iccp_png])
def test_metadata_chunk_bombs_are_refused_on_every_image_endpoint(client, make_png):
    data = make_png()
    assert len(data) < 100_000  # small on the wire, 2 MB inflated
    for name, post in image_posts(client):
        body = assert_problem(post(data), 413)
        assert "inflates" in body["detail"], name
    assert client.get("/v1/garments").json() == []
    assert_healthy(client)


def test_nul_characters_are_refused(client):
    r = client.post("/v1/trials", json={"source": "robot", "policy": "a\u0000b"})
    assert_problem(r, 422)
    r = client.post("/v1/trials", json={"source": "robot", "policy": "p", "cell": "\u0000"})
    assert_problem(r, 422)
    for url in (
        "/v1/trials?policy=%00",
        "/v1/trials/ab%00cd",
        "/v1/decision-matrix?cell=x%00",
        "/v1/stats/steps?policy=%00",
        "/v1/stats/compare?a=%00&b=x",
        "/v1/trials/abc%00/steps/1/images/image",
    ):
        assert_problem(client.get(url), 422)
    r = client.post(
        "/v1/garments",
        files={"flat_image": ("a.png", png_bytes(), "image/png")},
        data={"name": "g\x00", "category": "tshirt"},
    )
    assert_problem(r, 422)
    assert client.get("/v1/trials").json() == []
    # inside free-form JSON a NUL is data, stored escaped and given back as sent
    trial_id = client.post("/v1/trials", json={"source": "robot", "policy": "p"}).json()["id"]
    body = step_body(1, 0.4, extra={"note": "a\u0000b"})
    assert client.post(f"/v1/trials/{trial_id}/steps", json=body).status_code == 201
    steps = client.get(f"/v1/trials/{trial_id}").json()["steps"]
    assert steps[0]["extra"] == {"note": "a\u0000b"}
    assert_healthy(client)


def test_bounds_on_paging_seeds_extra_and_candidates(client):
    for query in ("offset=9223372036854775808", "offset=-1", "limit=100000", "limit=0"):
        assert_problem(client.get(f"/v1/trials?{query}"), 422)
    candidates = {
        "segments": [{"type": "solid", "x1": 0, "y1": 0, "x2": 10, "y2": 10}],
        "crossings": [{"type": "shoulder", "x": 150, "y": 150}],
    }
    for seed in (-1, 2**64, 10**40):
        r = client.post(
            "/v1/grasp", json={"candidates": candidates, "policy": "random", "seed": seed}
        )
        assert_problem(r, 422)
    r = client.post(
        "/v1/grasp",
        files={"image": ("a.png", png_bytes(), "image/png")},
        data={"policy": "random", "seed": "-5"},
    )
    assert_problem(r, 422)
    ok = client.post("/v1/grasp", json={"candidates": candidates, "policy": "random", "seed": 7})
    assert ok.status_code == 200, ok.text

    many = {
        "segments": [
            {"type": "solid", "x1": i, "y1": 0, "x2": i + 1, "y2": 1} for i in range(10_000)
        ],
        "crossings": [{"type": "shoulder", "x": i, "y": 5} for i in range(10_000)],
    }
    assert_problem(client.post("/v1/grasp", json={"candidates": many}), 422)

    trial_id = client.post("/v1/trials", json={"source": "robot", "policy": "p"}).json()["id"]
    nested: dict = {}
    for _ in range(500):
        nested = {"n": nested}
    deep_raw = json.dumps(step_body(1, 0.4, extra=nested))
    r = client.post(
        f"/v1/trials/{trial_id}/steps",
        content=deep_raw,
        headers={"content-type": "application/json"},
    )
    assert_problem(r, 422)
    nine: dict = {"leaf": 1}
    for _ in range(8):
        nine = {"n": nine}
    assert_problem(
        client.post(f"/v1/trials/{trial_id}/steps", json=step_body(1, 0.4, extra=nine)), 422
    )
    huge = step_body(1, 0.4, extra={"blob": "x" * 100_000})
    assert_problem(client.post(f"/v1/trials/{trial_id}/steps", json=huge), 422)
    assert client.get(f"/v1/trials/{trial_id}").json()["steps"] == []
    fine = step_body(1, 0.4, extra={"score": 0.5, "table_m": {"left": [0.1, 0.2]}})
    assert client.post(f"/v1/trials/{trial_id}/steps", json=fine).status_code == 201
    assert_healthy(client)


@pytest.fixture
def refuse_writes(monkeypatch, backend):
    """Writes under the data folder fail with the errno given (disk full, read-only...)."""
    original = pathlib.Path.write_bytes
    state = {"errno": None}

    def write_bytes(self, data):
        if state["errno"] is not None and str(self).startswith(str(backend.data_dir)):
            raise OSError(
                state["errno"], f"simulated: {errno.errorcode[state['errno']]}", str(self)
            )
        return original(self, data)

    def mkstemp(*args, dir=None, **kwargs):  # the atomic writes' temporary file
        if state["errno"] is not None and str(dir).startswith(str(backend.data_dir)):
            raise OSError(state["errno"], f"simulated: {errno.errorcode[state['errno']]}", dir)
        return original_mkstemp(*args, dir=dir, **kwargs)

    original_mkstemp = tempfile.mkstemp
    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    return state


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES, errno.EROFS])
def test_a_data_folder_that_refuses_writes_is_a_503(client, refuse_writes, code, backend):
    trial_id = new_step(client)
    refuse_writes["errno"] = code
    posts = [
        client.post(
            "/v1/cells/c1/background", files={"image": ("a.png", png_bytes(), "image/png")}
        ),
        client.post(
            f"/v1/trials/{trial_id}/steps/1/images",
            files={"image": ("a.png", png_bytes(), "image/png")},
        ),
    ]
    for r in posts:
        body = assert_problem(r, 503)
        assert body["type"].endswith("/storage-unavailable")
        assert int(r.headers["retry-after"]) > 0
        assert errno.errorcode[code] in body["detail"]
    ready = client.get("/readyz")
    assert ready.status_code == 503
    assert ready.json()["data_dir"]["writable"] is False
    # nothing half-stored: no manifest, no temporary file
    assert client.get(f"/v1/trials/{trial_id}/images").json() == []
    assert not list(backend.data_dir.rglob("*.tmp"))
    refuse_writes["errno"] = None
    assert client.get("/readyz").json()["data_dir"]["writable"] is True
    assert_healthy(client)


def test_readyz_reports_a_full_data_folder(make_client):
    client = make_client(min_free_bytes=2**62)
    r = client.get("/readyz")
    assert r.status_code == 503
    state = r.json()["data_dir"]
    assert state["writable"] is False and "below SIS_MIN_FREE_BYTES" in state["error"]
    assert client.get("/healthz").status_code == 200


def test_an_exhausted_pool_is_a_503_and_healthz_still_answers(make_client):
    client = make_client(
        database_pool_size=1,
        database_max_overflow=0,
        database_pool_timeout_s=0.5,
        worker_threads=2,
    )
    held = client.app.state.engine.connect()
    try:
        r = client.get("/v1/trials")
        body = assert_problem(r, 503)
        assert body["type"].endswith("/service-busy") and int(r.headers["retry-after"]) > 0
    finally:
        held.close()
    assert client.get("/v1/trials").status_code == 200


def test_healthz_answers_while_every_worker_thread_waits(make_client):
    client = make_client(
        database_pool_size=1, database_max_overflow=0, database_pool_timeout_s=60, worker_threads=2
    )
    held = client.app.state.engine.connect()
    with ThreadPoolExecutor(2) as pool:
        waiting = [pool.submit(client.get, "/v1/trials") for _ in range(2)]
        time.sleep(0.5)  # let both take the two worker threads
        health = client.get("/healthz")
        still_waiting = [not f.done() for f in waiting]
        held.close()
        replies = [f.result() for f in waiting]
    assert health.status_code == 200
    assert still_waiting == [True, True]
    assert [r.status_code for r in replies] == [200, 200]


@pytest.fixture
def live_server(backend):
    """The app under uvicorn on a loopback port, for what needs a real socket."""
    servers = []

    def start(**overrides) -> int:
        port = free_port()
        app = create_app(backend.settings(**overrides))
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 120
        while not server.started:
            assert thread.is_alive() and time.monotonic() < deadline, "server did not start"
            time.sleep(0.05)
        servers.append((server, thread))
        return port

    yield start
    for server, thread in servers:
        server.should_exit = True
        thread.join(timeout=30)


def test_a_body_shorter_than_declared_times_out_with_408(live_server):
    port = live_server(body_timeout_s=1.0)
    with socket.create_connection(("127.0.0.1", port), timeout=60) as sock:
        sock.sendall(
            b"POST /v1/trials HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n"
            b'{"source": "robot",'
        )
        reply = b""
        while b"\r\n\r\n" not in reply or not reply.rstrip().endswith(b"}"):
            chunk = sock.recv(65536)
            if not chunk:
                break
            reply += chunk
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 408"), reply
    assert b"application/problem+json" in head
    assert json.loads(body)["status"] == 408
    with socket.create_connection(("127.0.0.1", port), timeout=60) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        assert sock.recv(65536).startswith(b"HTTP/1.1 200")
