"""A whole survey site for the browser tests, started once per test module.

:func:`live_site` migrates a fresh SQLite database, imports a manifest of real H.264 clips,
and serves the app under uvicorn on a free loopback port, behind :class:`RequestLog`: an ASGI
wrapper that records every request (method, path, status, when its response went out) and can
hold back the answer to ``POST /survey/clip`` for a while, after the app has stored it (a slow
acknowledgement). :func:`platform_server` is a stand-in for Prolific's return URL on loopback
that records the completion codes it receives.

Participants of one module share the site; each test uses its own platform ids and checks its
own rows, so tests stay independent without a server per test.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from analysis.keys import FEATURE_KEYS

__all__ = ["LiveSite", "Platform", "RequestLog", "clip_manifest", "live_site", "platform_server"]


def clip_manifest(folder: Path, video: Path, n_clips: int, *, duration_s: float) -> Path:
    """A renderer-style manifest of ``n_clips`` copies of ``video`` (ids ``clip-000``...)."""
    folder.mkdir(parents=True, exist_ok=True)
    clips = []
    for i in range(n_clips):
        clip_id = f"clip-{i:03d}"
        shutil.copyfile(video, folder / f"{clip_id}.mp4")
        clips.append(
            {
                "clip_id": clip_id,
                "video": f"{clip_id}.mp4",
                "poster": None,
                "source": "browser-test",
                "source_sha256": None,
                "location": None,
                "vehicle_id": i + 1,
                "start_frame": 0,
                "end_frame": int(duration_s * 10) - 1,
                "fps": 30,
                "width": 160,
                "height": 90,
                "duration_s": duration_s,
                "features": {k: 0.1 * i for k in FEATURE_KEYS},
            }
        )
    manifest = {
        "schema_version": 1,
        "created_at": "2026-12-15T00:00:00+00:00",
        "renderer": {"version": "test", "settings": {"seconds": duration_s, "fps": 30}},
        "clips": clips,
    }
    path = folder / "manifest.json"
    path.write_text(json.dumps(manifest))
    return path


@dataclass
class Hit:
    method: str
    path: str
    status: int
    #: time.time() when the response started going out (wall clock, as the pages' Date.now()).
    sent_at: float


@dataclass
class RequestLog:
    """ASGI wrapper: logs every request; ``hold_clip_post_s`` delays POST /survey/clip's answer."""

    app: Any
    hits: list[Hit] = field(default_factory=list)
    hold_clip_post_s: float = 0.0
    #: time.time() when the app had finished each held POST (its row committed).
    stored_at: list[float] = field(default_factory=list)

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method, path = scope["method"], scope["path"]
        hold = self.hold_clip_post_s if (method, path) == ("POST", "/survey/clip") else 0.0
        held: list[dict] = []

        async def capture(message: dict) -> None:
            if hold:
                held.append(message)
                return
            if message["type"] == "http.response.start":
                self.hits.append(Hit(method, path, message["status"], time.time()))
            await send(message)

        await self.app(scope, receive, capture)
        if hold:
            self.stored_at.append(time.time())
            await asyncio.sleep(hold)
            for message in held:
                if message["type"] == "http.response.start":
                    self.hits.append(Hit(method, path, message["status"], time.time()))
                await send(message)


@dataclass
class LiveSite:
    url: str
    settings: Any
    log: RequestLog
    database_url: str

    @contextlib.contextmanager
    def session(self) -> Iterator[Any]:
        """A Session that sees the app's latest commits (autocommit reads on SQLite)."""
        from sqlalchemy import create_engine, event
        from sqlalchemy.orm import Session

        engine = create_engine(self.database_url, connect_args={"timeout": 30})

        @event.listens_for(engine, "connect")
        def _autocommit(dbapi_connection: Any, _record: Any) -> None:
            dbapi_connection.isolation_level = None

        try:
            with Session(engine) as session:
                yield session
        finally:
            engine.dispose()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def live_site(folder: Path, manifest: Path, **overrides: Any) -> Iterator[LiveSite]:
    """The survey app on a fresh SQLite database with ``manifest``'s clips, under uvicorn."""
    import uvicorn
    from sqlalchemy.orm import Session

    from app.db import make_engine, upgrade
    from app.main import create_app
    from app.services.clips import import_manifest
    from app.settings import Settings

    folder.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{folder / 'survey.db'}"
    upgrade(url)
    engine = make_engine(url)
    try:
        with Session(engine) as session:
            import_manifest(session, manifest)
    finally:
        engine.dispose()
    values: dict[str, Any] = {
        "database_url": url,
        "admin_token": "browser-test-admin-token-0123456789",
        "clips_per_participant": 3,
        "clips_dir": None,
        "demo": False,
        "secure_cookies": False,
    }
    settings = Settings(**(values | overrides))
    log = RequestLog(create_app(settings))
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(log, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    try:
        yield LiveSite(f"http://127.0.0.1:{port}", settings, log, url)
    finally:
        server.should_exit = True
        thread.join(15)


@dataclass
class Platform:
    """Prolific's return URL, on loopback: ``url`` receives ``?cc=CODE``."""

    url: str
    codes: list[tuple[str, float]] = field(default_factory=list)  #: (code, time.time())


@contextlib.contextmanager
def platform_server() -> Iterator[Platform]:
    platform = Platform(url="")

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            query = parse_qs(urlsplit(self.path).query)
            for code in query.get("cc", []):
                platform.codes.append((code, time.time()))
            body = b"<!doctype html><html lang='en'><title>Study platform</title><p>Thank you."
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: object) -> None:  # noqa: A002
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    platform.url = f"http://127.0.0.1:{server.server_address[1]}/done"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield platform
    finally:
        server.shutdown()
        server.server_close()
