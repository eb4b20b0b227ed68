"""HTTP edges: refusals the client can read (no reset), the server's keep-alive outliving the
clients and the proxy, numbers Python will not convert, and the schema findings (Allow on 405,
3.0 as an integer, the planner's ``model`` type)."""

from __future__ import annotations

import http.client
import json
import re
import socket
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from app.server import KEEP_ALIVE_S
from tests.app.test_planner import scene
from tests.app.test_survey_api import answer, start

JSON = {"Content-Type": "application/json"}
REPO = Path(__file__).resolve().parents[2]


def _post_whole_body(port: int, path: str, body: bytes, *headers: bytes) -> bytes:
    """Send a request and its whole body, as most clients do before they read the answer, then
    read the answer: a server that answered and closed before reading the body resets the
    connection, and the send fails with ECONNRESET (or EPIPE)."""
    head = b"\r\n".join(
        [
            f"POST {path} HTTP/1.1".encode(),
            b"Host: x",
            b"Content-Type: application/json",
            f"Content-Length: {len(body)}".encode(),
            *headers,
        ]
    )
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(head + b"\r\n\r\n")
        sock.sendall(body)
        reply = b""
        while chunk := sock.recv(65536):
            reply += chunk
    return reply


def _status(reply: bytes) -> int:
    return int(reply.split(b" ", 2)[1])


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_refusals_sent_before_the_body_is_read_reach_the_client(live_server: Any) -> None:
    server = live_server()
    big = b'{"x": "' + b"a" * 8_000_000 + b'"}'
    planner = "/api/v1/planner/evaluate"
    cross = _post_whole_body(server.port, planner, big, b"Origin: https://evil.example")
    assert _status(cross) == 403 and b"cross-site" in cross
    # Over a route's limit, up to the drain bound (1 MB) it is still read and discarded.
    over = _post_whole_body(server.port, "/api/v1/responses", big[:900_000])
    assert _status(over) == 413 and b"64,000" in over


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_busy_heavy_pool_answers_503_with_retry_after_not_a_reset(live_server: Any) -> None:
    server = live_server(heavy_workers=1, heavy_queue=0)
    # One heavy request holds the only heavy slot while its body is still arriving ...
    with socket.create_connection(("127.0.0.1", server.port)) as holder:
        holder.sendall(
            b"POST /api/v1/planner/evaluate HTTP/1.1\r\nHost: x\r\n"
            b"Content-Type: application/json\r\nContent-Length: 200000\r\n\r\n{"
        )
        time.sleep(0.3)
        # ... so the next one, sent whole, is refused, and its client reads the refusal.
        big = json.dumps({"scenes": [scene()] * 20, "pad": "a" * 8_000_000}).encode()
        busy = _post_whole_body(server.port, "/api/v1/planner/evaluate", big)
    assert _status(busy) == 503 and b"\r\nretry-after: 2\r\n" in busy.lower()
    assert b"heavy" in busy


def test_keep_alive_outlives_the_clients_and_caddy_in_front() -> None:
    # Closing an idle connection just as a client reuses it drops that request: the server
    # must keep connections longer than any client or proxy keeps them idle.
    assert httpx.Limits().keepalive_expiry == 5.0
    caddy = (REPO / "deploy" / "Caddyfile").read_text()
    upstream = re.search(r"transport http \{[^}]*keepalive (\d+)s", caddy)
    assert upstream is not None, "deploy/Caddyfile sets no upstream keepalive"
    assert int(upstream.group(1)) < KEEP_ALIVE_S
    # Browsers talking to the server directly: Chromium keeps an idle socket 300 s at most,
    # Firefox 115 s (network.http.keep-alive.timeout).
    assert KEEP_ALIVE_S > 300


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_an_idle_connection_is_still_open_after_the_clients_expiry(live_server: Any) -> None:
    server = live_server()
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    try:
        conn.request("GET", "/healthz")
        assert conn.getresponse().read() == b'{"status":"ok"}'
        assert conn.sock is not None
        local = conn.sock.getsockname()
        time.sleep(6.5)  # longer than httpx's 5 s, which the server's 5 s used to equal
        conn.request("GET", "/healthz")  # on the same connection: the server kept it open
        assert conn.getresponse().read() == b'{"status":"ok"}'
        assert conn.sock is not None and conn.sock.getsockname() == local
    finally:
        conn.close()


@pytest.mark.parametrize(
    "path", ["/api/v1/planner/evaluate", "/api/v1/participants", "/api/v1/responses"]
)
def test_a_huge_integer_in_a_body_is_422(
    client: TestClient, admin_headers: dict[str, str], path: str
) -> None:
    body = '{"horizon_s": ' + "9" * 60_000 + "}"
    r = client.post(path, content=body, headers=JSON | admin_headers)
    assert r.status_code == 422, r.text
    assert "4,300 digits" in r.json()["detail"][0]["msg"] or "4300 digits" in r.text


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_huge_integer_in_a_heavy_planner_body_is_422(client: TestClient) -> None:
    body = '{"horizon_s": ' + "9" * 70_000 + "}"  # over the inline size: a heavy worker reads it
    r = client.post("/api/v1/planner/evaluate", content=body, headers=JSON)
    assert r.status_code == 422 and "4300 digits" in r.text


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize(
    ("path", "allow"),
    [
        ("/api/v1/fits", "GET, HEAD, POST"),
        ("/api/v1/responses", "GET, HEAD, POST"),
        ("/api/v1/participants", "POST"),
        ("/api/v1/fits/7", "GET, HEAD"),
    ],
)
def test_a_405_allows_every_method_the_schema_documents(
    client: TestClient, path: str, allow: str
) -> None:
    r = client.options(path)
    assert (r.status_code, r.headers["allow"]) == (405, allow)


def test_integral_numbers_are_integers_and_nothing_else_is(
    client: TestClient, imported_clips: list[str]
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    for wrong in (2.5, "2", True):
        body = answer(pid, clip)
        body["behavior"]["aggressive"] = wrong
        r = client.post("/api/v1/responses", json=body, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "behavior.aggressive"
    body = answer(pid, clip)
    body["behavior"]["aggressive"] = 3.0
    assert client.post("/api/v1/responses", json=body, headers=auth).status_code == 201
    export = client.get("/api/v1/responses", headers={"Authorization": "Bearer " + _admin()})
    assert export.json()[0]["aggressive"] == 3


def _admin() -> str:
    from tests.app.conftest import ADMIN_TOKEN

    return ADMIN_TOKEN


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize("model", [True, 1.5, None, [], {}])
def test_the_planner_refuses_a_model_of_the_wrong_type_in_scenes_too(
    client: TestClient, model: Any
) -> None:
    for body, field in (
        ({"scenes": [scene(model=model)]}, "scenes.0.model"),
        (scene(model=model), "model"),
    ):
        r = client.post("/api/v1/planner/evaluate", json=body)
        assert r.status_code == 422
        assert all(item["field"].startswith(field) for item in r.json()["detail"]), r.text
    assert client.post("/api/v1/planner/evaluate", json=scene(model=3.0)).status_code == 200
