"""The deployment's reverse proxy (``deploy/Caddyfile``, ``docker-compose.yml``): Caddy's own
checker accepts the file, and a real Caddy run from it in front of a live app serves TLS,
refuses an oversized body itself, and forwards what the app needs to set HSTS and to refuse
cross-site requests. (Docker itself cannot run here; the compose file is checked as data.)"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml

from tests.conftest import REPO, _need

CADDYFILE = REPO / "deploy" / "Caddyfile"

pytestmark = pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)


@pytest.fixture(scope="module")
def caddy() -> str:
    path = shutil.which("caddy")
    if path is None:
        _need("Caddy", "caddy is not installed (apt-get install caddy)")
    assert path is not None
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_caddyfile_is_valid_for_caddy(caddy: str, db_url: str, tmp_path: Path) -> None:
    env = os.environ | {"XDG_DATA_HOME": str(tmp_path), "XDG_CONFIG_HOME": str(tmp_path)}
    result = subprocess.run(
        [caddy, "validate", "--adapter", "caddyfile", "--config", str(CADDYFILE)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert result.returncode == 0 and "Valid configuration" in result.stdout + result.stderr
    formatted = subprocess.run(
        [caddy, "fmt", str(CADDYFILE)], capture_output=True, text=True, timeout=60
    )
    assert formatted.stdout == CADDYFILE.read_text()  # kept in Caddy's own format


def test_compose_exposes_only_the_proxy(db_url: str) -> None:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    services = compose["services"]
    assert set(services) == {"db", "migrate", "app", "proxy"}
    assert "ports" not in services["app"] and "ports" not in services["db"]
    assert services["proxy"]["ports"] == ["80:80", "443:443"]
    assert "./deploy/Caddyfile:/etc/caddy/Caddyfile:ro" in services["proxy"]["volumes"]
    env = services["app"]["environment"]
    assert env["FORWARDED_ALLOW_IPS"] == "*" and "32 characters" in env["TDBM_ADMIN_TOKEN"]
    assert services["app"]["command"][-2:] == ["--workers", "2"]


@pytest.fixture
def proxied(caddy: str, live_server: Any, tmp_path: Path) -> Iterator[tuple[str, Any]]:
    server = live_server()
    https_port = _free_port()
    env = os.environ | {
        "TDBM_SITE_ADDRESS": "localhost",
        "TDBM_HTTP_PORT": str(_free_port()),
        "TDBM_HTTPS_PORT": str(https_port),
        "TDBM_APP_HOST": "localhost",
        "TDBM_APP_PORT": str(server.port),
        "XDG_DATA_HOME": str(tmp_path / "data"),
        "XDG_CONFIG_HOME": str(tmp_path / "config"),
    }
    log = (tmp_path / "caddy.log").open("wb")
    process = subprocess.Popen(
        [caddy, "run", "--adapter", "caddyfile", "--config", str(CADDYFILE)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"https://localhost:{https_port}"
    try:
        deadline = time.monotonic() + 30
        while True:
            assert process.poll() is None, (tmp_path / "caddy.log").read_text()[-2000:]
            try:
                if httpx.get(f"{url}/healthz", verify=False, timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, (tmp_path / "caddy.log").read_text()[-2000:]
            time.sleep(0.2)
        yield url, server
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
        log.close()


@pytest.mark.slow
def test_caddy_in_front_of_the_app(proxied: tuple[str, Any], imported_clips: list[str]) -> None:
    url, server = proxied
    with httpx.Client(base_url=url, verify=False, timeout=30) as client:
        page = client.get("/")
        assert page.status_code == 200 and page.url.scheme == "https"
        # The app saw https through the proxy's X-Forwarded-Proto: HSTS, Secure cookies.
        assert page.headers["strict-transport-security"].startswith("max-age=")
        assert "server" not in page.headers
        # Caddy refuses an oversized body itself, from its Content-Length (its 413 is plain
        # text: the app, whose 413s are JSON, never saw the request); a normal one goes through.
        big = client.post("/api/v1/responses", content=b"x" * 70_000)
        assert (big.status_code, big.text) == (
            413,
            "request body is over the limit of 64,000 bytes",
        )
        created = client.post("/api/v1/participants", json={})
        assert created.status_code == 201
        # The Host survives the proxy, so the app's same-site check still tells sites apart.
        form = {"consent": "yes", "PROLIFIC_PID": "p-1", "SESSION_ID": "s-1"}
        evil = client.post("/survey/consent", data=form, headers={"Origin": "https://evil.example"})
        assert evil.status_code == 403
        own = client.post(
            "/survey/consent", data=form, headers={"Origin": url}, follow_redirects=False
        )
        assert own.status_code == 303 and "secure" in own.headers["set-cookie"].lower()
