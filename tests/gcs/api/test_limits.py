"""Slow and vanishing clients: a body-read deadline, client disconnects counted apart from server errors,
a cap on event streams per client, and one database poll per tick for all streams of a mission."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from gcs.api.app import create_app
from tests.gcs.api.helpers import demo_mission
from tests.gcs.api.standin import quick_plan, quick_upload
from tests.gcs.api.support import LiveServer, make_settings

HEAD = (b"POST /v1/missions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"Content-Length: 1000\r\n\r\n")


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None), body_timeout=1.0,
                             header_timeout=1.0, max_streams_per_client=3, plan_workers=1)
    live = LiveServer(create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload))
    yield live
    live.stop()


def _metric(server: LiveServer, name: str, **labels: str) -> float:
    total = 0.0
    for line in httpx.get(f"{server.url}/metrics").text.splitlines():
        if line.startswith(name + "{") and all(f'{k}="{v}"' in line for k, v in labels.items()):
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_a_body_that_never_arrives_is_answered_408_within_the_deadline(server: LiveServer) -> None:
    """Content-Length: 1000 and 10 bytes sent: answered 408 and closed after body_timeout (1 s), not held."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=15) as s:
        s.sendall(HEAD + b'{"name": "')
        answer = b""
        while True:  # the socket's own 15 s timeout fails the test when the service holds the connection
            chunk = s.recv(4096)
            if not chunk:
                break
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b'"error":"request_timeout"' in answer, answer
    assert _metric(server, "gcs_http_request_duration_seconds_count", route="/v1/missions", status="408") == 1


@pytest.mark.parametrize("sent", [b"", b"GET /healthz HT", b"POST /v1/missions HTTP/1.1\r\nHost: 127.0.0.1\r\nCont"])
def test_a_request_whose_headers_never_end_is_closed_within_the_deadline(server: LiveServer, sent: bytes) -> None:
    """uvicorn alone holds a connection that never finishes its headers for ever; header_timeout (1 s) closes it."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=15) as s:
        s.sendall(sent)
        assert s.recv(4096) == b""  # closed (the socket's 15 s timeout fails the test when it is held)
    with socket.create_connection(("127.0.0.1", server.port), timeout=15) as s:  # a whole request still works
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert s.recv(4096).startswith(b"HTTP/1.1 200")


def test_a_client_that_disconnects_mid_body_is_not_a_server_error(
    server: LiveServer, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    for path in ("/v1/missions", f"/v1/missions/{'0' * 32}/uploads"):
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
            s.sendall(HEAD.replace(b"/v1/missions", path.encode()) + b'{"name": "')
    deadline = time.monotonic() + 10
    while _metric(server, "gcs_http_client_disconnects_total") < 2:
        assert time.monotonic() < deadline, httpx.get(f"{server.url}/metrics").text
        time.sleep(0.05)
    assert _metric(server, "gcs_http_client_disconnects_total", route="/v1/missions") == 1
    assert _metric(server, "gcs_http_request_duration_seconds_count", status="500") == 0
    assert _metric(server, "gcs_http_request_duration_seconds_count", status="400") == 0
    assert _metric(server, "gcs_http_request_duration_seconds_count", status="499") == 2
    assert not [r for r in caplog.records if "unhandled" in r.getMessage() or r.levelno >= logging.ERROR]


def _open_stream(url: str, opened: threading.Event, stop: threading.Event, out: list[Any]) -> None:
    with httpx.Client(timeout=30) as c, c.stream("GET", url) as r:
        out.append(r.status_code)
        opened.set()
        if r.status_code != 200:
            return
        for _ in r.iter_lines():
            if stop.is_set():
                return


def test_event_streams_per_client_are_capped(server: LiveServer) -> None:
    mid = httpx.post(f"{server.url}/v1/missions", json=demo_mission("slow:20")).json()["id"]
    url = f"{server.url}/v1/missions/{mid}/events?max_seconds=30"
    stop = threading.Event()
    codes: list[Any] = []
    threads = []
    for _ in range(3):
        opened = threading.Event()
        t = threading.Thread(target=_open_stream, args=(url, opened, stop, codes), daemon=True)
        t.start()
        assert opened.wait(10)
        threads.append(t)
    assert codes == [200, 200, 200]
    r = httpx.get(url, timeout=10)
    assert r.status_code == 429 and r.json()["error"] == "too_many_streams" and int(r.headers["retry-after"]) > 0
    assert httpx.get(f"{server.url}/v1/missions/{mid}").status_code == 200  # other reads are not capped
    stop.set()
    httpx.delete(f"{server.url}/v1/missions/{mid}")  # ends the streams (cancelled is terminal)
    for t in threads:
        t.join(20)
    deadline = time.monotonic() + 10
    while httpx.get(f"{server.url}/v1/missions/{mid}/events?max_seconds=1").status_code != 200:
        assert time.monotonic() < deadline, "stream slots were not given back"
        time.sleep(0.1)


def test_many_streams_of_a_mission_share_one_database_poll(tmp_path: Path) -> None:
    """Twenty streams watching one planning mission read the database once per tick, not twenty times
    (the per-stream reads that starved status requests under many streams)."""
    settings = make_settings(tmp_path, (f"sqlite:///{tmp_path / 'db.sqlite3'}", None), max_streams_per_client=50)
    app = create_app(settings, plan_fn=quick_plan, upload_fn=quick_upload)
    store = app.state.services.store
    calls = {"n": 0}

    def counted(method: Any) -> Any:
        def call(*args: Any) -> Any:
            calls["n"] += 1
            return method(*args)
        return call

    store.mission_status = counted(store.mission_status)
    store.mission_statuses = counted(store.mission_statuses)
    live = LiveServer(app)
    try:
        mid = httpx.post(f"{live.url}/v1/missions", json=demo_mission("slow:60")).json()["id"]
        stop = threading.Event()
        codes: list[Any] = []
        for _ in range(20):
            opened = threading.Event()
            threading.Thread(target=_open_stream, args=(f"{live.url}/v1/missions/{mid}/events?max_seconds=30",
                                                        opened, stop, codes), daemon=True).start()
            assert opened.wait(10)
        assert codes == [200] * 20
        before, t0 = calls["n"], time.monotonic()
        time.sleep(2.0)
        polls, seconds = calls["n"] - before, time.monotonic() - t0
        ticks = seconds / 0.2
        assert polls <= 1.5 * ticks + 2, (polls, ticks)  # 20 streams polling on their own: ~20 per tick
        stop.set()
        httpx.delete(f"{live.url}/v1/missions/{mid}")
    finally:
        live.stop()
