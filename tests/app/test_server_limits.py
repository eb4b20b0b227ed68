"""Limits that need a real server and raw sockets: header and body deadlines, a
body refused before it is sent, a participant answered while a 13 MB planner batch runs, and
``tdbm serve --workers 2`` leaving nothing behind when its master is killed."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from serveprocess import ServeProcess

from tests.app.test_survey_api import answer

pytestmark = pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)


def _connect(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.settimeout(10)
    return sock


def _read_all(sock: socket.socket) -> bytes:
    data = b""
    while chunk := sock.recv(65536):
        data += chunk
    return data


def test_slow_headers_get_408_and_the_connection_closed(live_server: Any) -> None:
    server = live_server(header_timeout_s=0.5)
    with _connect(server.port) as silent, _connect(server.port) as slow:
        slow.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")  # the blank line never comes
        t0 = time.monotonic()
        reply = _read_all(slow)
        waited = time.monotonic() - t0
        assert reply.startswith(b"HTTP/1.1 408 ") and 0.3 < waited < 5
        assert _read_all(silent).startswith(b"HTTP/1.1 408 ")  # a connection that sent nothing
    # A normal client, keeping its connection alive across requests, is unaffected.
    with httpx.Client(base_url=server.url) as client:
        for _ in range(3):
            assert client.get("/healthz").status_code == 200
            time.sleep(0.3)


def test_slow_bodies_get_408(live_server: Any) -> None:
    server = live_server(body_timeout_s=0.5)
    with _connect(server.port) as sock:
        sock.sendall(
            b"POST /api/v1/participants HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b'Content-Length: 100\r\n\r\n{"exter'
        )
        t0 = time.monotonic()
        reply = _read_all(sock)
        assert reply.startswith(b"HTTP/1.1 408 ") and time.monotonic() - t0 < 5
        assert b"did not arrive within 0.5 s" in reply


def test_a_body_over_the_limit_is_refused_before_it_is_sent(live_server: Any) -> None:
    server = live_server()
    with _connect(server.port) as sock:
        sock.sendall(
            b"POST /api/v1/planner/evaluate HTTP/1.1\r\nHost: x\r\n"
            b"Content-Type: application/json\r\nContent-Length: 50000000\r\n\r\n"
        )  # ... and not one byte of the 50 MB
        reply = _read_all(sock)
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 413 ")
    assert json.loads(body)["detail"] == (
        "request body is 50,000,000 bytes; the limit is 16,000,000 bytes"
    )


def _planner_batch(n_scenes: int = 20, n_neighbors: int = 100, n_history: int = 200) -> bytes:
    """A ~13 MB batch whose every neighbour has a 20 s history (the feature pipeline runs)."""
    scenes = []
    for _ in range(n_scenes):
        neighbors = []
        for i in range(n_neighbors):
            x0, lane = 10.0 * (i - n_neighbors / 2), 1 + i % 3
            y = (lane - 0.5) * 3.7
            history = [
                [round(0.1 * k, 2), round(x0 - 2.5 * (n_history - k), 3), y, 25.0]
                for k in range(n_history)
            ]
            neighbors.append(
                {"id": str(i), "x": x0, "y": y, "speed": 25.0, "lane": lane, "history": history}
            )
        scenes.append(
            {
                "road": {"lanes": 3, "lane_width": 3.7},
                "ego": {"x": 0.5, "y": 5.55, "speed": 25, "lane": 2},
                "neighbors": neighbors,
                "cost": "both",
            }
        )
    return json.dumps({"scenes": scenes}).encode()


@pytest.mark.slow
def test_participants_are_answered_while_a_planner_batch_runs(
    live_server: Any, imported_clips: list[str]
) -> None:
    server = live_server()
    raw = _planner_batch()
    assert len(raw) > 12_000_000
    with httpx.Client(base_url=server.url, timeout=120) as client:
        created = client.post("/api/v1/participants", json={}).json()
        pid, auth = created["participant_id"], {"Authorization": f"Bearer {created['token']}"}
        # Warm the worker process so the batch below measures work, not start-up.
        assert client.post("/api/v1/planner/evaluate", content=raw[:0] or b"{}").status_code == 422
        result: dict[str, Any] = {}

        def run_batch() -> None:
            t0 = time.monotonic()
            r = client.post(
                "/api/v1/planner/evaluate",
                content=raw,
                headers={"Content-Type": "application/json"},
            )
            result.update(status=r.status_code, seconds=time.monotonic() - t0, body=r.json())

        batch = threading.Thread(target=run_batch)
        batch.start()
        time.sleep(1.5)  # the batch is being parsed and scored by now
        latencies = []
        while batch.is_alive() and len(latencies) < 20:
            t0 = time.monotonic()
            nxt = client.get(f"/api/v1/participants/{pid}/next", headers=auth)
            latencies.append(time.monotonic() - t0)
            assert nxt.status_code == 200
            time.sleep(0.1)
        still_running = batch.is_alive()
        batch.join(120)
    assert result["status"] == 200 and len(result["body"]["results"]) == 20
    assert still_running or len(latencies) >= 5, result  # the requests overlapped the batch
    # Answered in well under the batch's time (which was 5.9 s on the event loop before).
    assert max(latencies) < min(1.0, result["seconds"] / 3), (latencies, result["seconds"])
    # And the response goes through too, in the same window.
    r = client_post = httpx.post(
        f"{server.url}/api/v1/responses", json=answer(pid, nxt.json()["clip_id"]), headers=auth
    )
    assert client_post.status_code == 201, r.text


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(x) for x in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split()[2] == "Z")


@pytest.mark.slow
def test_killing_the_master_of_several_workers_leaves_nothing_serving(
    db_url: str, engine: Any, tmp_path: Path
) -> None:
    master = ServeProcess(db_url, tmp_path, workers=2)
    try:
        master.start()
        assert master.process is not None
        deadline = time.monotonic() + 30
        while len(workers := _children(master.process.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        # The workers' own children (heavy-work processes) must go too.
        family = workers + [p for w in workers for p in _children(w)]
        assert len(workers) >= 2, workers
        master.kill()
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in family) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in family), [p for p in family if _alive(p)]
        with pytest.raises(httpx.ConnectError):
            httpx.get(f"{master.url}/healthz", timeout=2)
        # And the port is free for the next start.
        again = ServeProcess(db_url, tmp_path, workers=2, port=master.port)
        try:
            again.start()
        finally:
            again.stop()
    finally:
        master.stop()
