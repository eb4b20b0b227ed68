"""Fixtures for the web-app tests, reused by tests/app/test_fits*.py and test_planner*.py.

Every database fixture is parametrized over the backends, so a test that asks for ``client``
(or ``engine``, ``db_session``, ...) runs once per backend:

``sqlite``      always: a file in a session temp folder, migrated once by ``alembic upgrade head``
``postgresql``  a fresh database ``tdbm_test_<random>`` created on the server named by
                ``TDBM_TEST_POSTGRES_URL`` (e.g. ``postgresql+psycopg://postgres@127.0.0.1:5432/
                postgres``), migrated once and dropped when the session ends. Locally skipped
                when the variable is unset or the server is unreachable; in CI (``CI`` set) that
                is a failure.

Fixtures (function scope unless said otherwise):

``db_url``        (session, per backend) URL of the migrated database
``engine``        an Engine on ``db_url``; every table is emptied before the test
``db_session``    a Session for checking rows; on SQLite it runs in autocommit so it always
                  sees the app's latest commits and never blocks the app's writers (so do not
                  use it to test transactional behaviour; use ``Session(engine)`` for that)
``make_settings`` ``make_settings(**overrides) -> Settings`` for ``db_url``, admin token
                  :data:`ADMIN_TOKEN`, 3 clips per participant, no clips dir
``settings``      ``make_settings()``
``app``           ``create_app(settings)``
``client``        a started ``TestClient(app, base_url="https://testserver")`` (https so the
                  Secure researcher cookie round-trips)
``admin_headers`` ``{"Authorization": "Bearer <ADMIN_TOKEN>"}``
``write_manifest`` ``write_manifest(folder, n_clips=4, *, duration_s=2.0, video=None,
                  features=None, prefix="clip") -> Path``: a renderer-style ``manifest.json``
                  (videos are copies of ``video`` or a few placeholder bytes)
``import_clips``  ``import_clips(manifest_path) -> ImportReport`` into the test database
``imported_clips`` four clips (placeholder videos, 2 s) imported; their ids, sorted
``h264_mp4``      (session) a real 2 s 160×90 H.264 MP4 (yuv420p, +faststart) made with PyAV
``live_server``   ``live_server(**settings_overrides) -> LiveServer`` (``.url``, ``.settings``,
                  ``.admin_token``, ``.port``): the app under a real uvicorn in a thread, with
                  the protocol and options ``tdbm serve`` uses (app.server.uvicorn_options), stopped
                  after the test; Secure cookies off (plain http on 127.0.0.1)

One backend only: ``@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)``.
App code that writes should open its transaction with ``app.db.begin_write(session)``
(BEGIN IMMEDIATE on SQLite; see app/db.py).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from starlette.exceptions import StarletteDeprecationWarning

# Starlette 1.x prefers the httpx2 package for its TestClient and warns (an error under our
# filterwarnings) when only httpx is installed; httpx works, so silence exactly that warning.
warnings.filterwarnings(
    "ignore",
    message="Using `httpx` with `starlette.testclient` is deprecated",
    category=StarletteDeprecationWarning,
)
from fastapi.testclient import TestClient  # noqa: E402
from sqlalchemy import Engine, text  # noqa: E402
from sqlalchemy.engine import make_url  # noqa: E402
from sqlalchemy.orm import Session  # noqa: E402

from analysis.keys import FEATURE_KEYS  # noqa: E402
from app.db import make_engine, upgrade  # noqa: E402
from app.main import create_app  # noqa: E402
from app.models import Base  # noqa: E402
from app.services.clips import ImportReport, import_manifest  # noqa: E402
from app.settings import Settings  # noqa: E402

ADMIN_TOKEN = "test-admin-token-0123456789-abcdefghij"

#: PostgreSQL application_name of the tests' inspection sessions (``db_session``).
INSPECTOR = "tdbm-test-inspector"

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]


def _need_postgres(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"PostgreSQL is required in CI: {reason}")
    pytest.skip(reason)


def _create_postgres_database() -> tuple[str, Callable[[], None]]:
    import psycopg

    server = os.environ.get("TDBM_TEST_POSTGRES_URL")
    if not server:
        _need_postgres("TDBM_TEST_POSTGRES_URL is not set")
    assert server is not None
    url = make_url(server)
    name = f"tdbm_test_{secrets.token_hex(6)}"
    conninfo = url.set(drivername="postgresql").render_as_string(hide_password=False)
    try:
        with psycopg.connect(conninfo, autocommit=True, connect_timeout=5) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
    except psycopg.OperationalError as exc:
        _need_postgres(f"PostgreSQL at {url.render_as_string()} is unreachable: {exc}")

    def drop() -> None:
        with psycopg.connect(conninfo, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    return url.set(database=name).render_as_string(hide_password=False), drop


@pytest.fixture(scope="session", params=BACKENDS)
def db_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'tdbm.db'}"
        upgrade(url)
        yield url
        return
    url, drop = _create_postgres_database()
    try:
        upgrade(url)
        yield url
    finally:
        drop()


@pytest.fixture(scope="session")
def _engines() -> Iterator[dict[str, Engine]]:
    engines: dict[str, Engine] = {}
    yield engines
    for engine in engines.values():
        engine.dispose()


def empty_tables(engine: Engine) -> None:
    """Delete every row of every table (the schema and alembic_version stay)."""
    tables = [t.name for t in Base.metadata.sorted_tables]
    with engine.begin() as conn:
        if engine.dialect.name == "postgresql":
            conn.execute(text(f"TRUNCATE {', '.join(tables)} RESTART IDENTITY CASCADE"))
        else:
            for name in reversed(tables):
                conn.execute(text(f"DELETE FROM {name}"))


@pytest.fixture
def engine(db_url: str, _engines: dict[str, Engine]) -> Engine:
    if db_url not in _engines:
        _engines[db_url] = make_engine(db_url)
    engine = _engines[db_url]
    empty_tables(engine)
    return engine


def _inspection_engine(db_url: str) -> Engine:
    """On SQLite, an engine whose sessions run in autocommit: every statement sees the latest
    commits and no lock is held between statements, so a test can keep a session open while
    the app (whose engine opens every transaction with BEGIN IMMEDIATE) writes."""
    if not db_url.startswith("sqlite"):
        # Named, so fault tests can terminate the app's connections and spare this one.
        return make_engine(db_url, connect_args={"application_name": INSPECTOR})
    from sqlalchemy import create_engine, event

    plain = create_engine(db_url, connect_args={"check_same_thread": False, "timeout": 30})

    @event.listens_for(plain, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None
        dbapi_connection.execute("PRAGMA foreign_keys=ON")
        dbapi_connection.execute("PRAGMA busy_timeout=30000")

    return plain


@pytest.fixture
def db_session(engine: Engine, db_url: str) -> Iterator[Session]:
    inspection = _inspection_engine(db_url)
    try:
        with Session(inspection, expire_on_commit=False) as session:
            yield session
    finally:
        inspection.dispose()


@pytest.fixture
def make_settings(engine: Engine, db_url: str) -> Callable[..., Settings]:
    def make(**overrides: Any) -> Settings:
        values: dict[str, Any] = {
            "database_url": db_url,
            "admin_token": ADMIN_TOKEN,
            "clips_per_participant": 3,
            "clips_dir": None,
            "demo": False,
        }
        values.update(overrides)
        return Settings(**values)

    return make


@pytest.fixture
def settings(make_settings: Callable[..., Settings]) -> Settings:
    return make_settings()


@pytest.fixture
def app(settings: Settings) -> FastAPI:
    return create_app(settings)


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app, base_url="https://testserver") as test_client:
        yield test_client


@pytest.fixture
def admin_headers() -> dict[str, str]:
    return {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def write_manifest(
    folder: Path,
    n_clips: int = 4,
    *,
    duration_s: float = 2.0,
    video: Path | None = None,
    features: list[dict[str, float | None]] | None = None,
    prefix: str = "clip",
    seed: int = 0,
) -> Path:
    """A renderer-style manifest of ``n_clips`` clips in ``folder``; returns its path.

    Features are drawn from a seeded normal unless given; the video files are copies of
    ``video`` (a real MP4) or a few placeholder bytes when the test never plays them.
    """
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    clips = []
    for i in range(n_clips):
        clip_id = f"{prefix}-{i:03d}"
        if video is not None:
            shutil.copyfile(video, folder / f"{clip_id}.mp4")
        else:
            (folder / f"{clip_id}.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)))
        (folder / f"{clip_id}.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(16))
        feats = (
            features[i]
            if features is not None
            else {k: float(v) for k, v in zip(FEATURE_KEYS, rng.normal(size=10), strict=True)}
        )
        clips.append(
            {
                "clip_id": clip_id,
                "video": f"{clip_id}.mp4",
                "poster": f"{clip_id}.png",
                "source": "sample_traffic.txt.gz",
                "source_sha256": "0" * 64,
                "location": None,
                "vehicle_id": 100 + i,
                "start_frame": 10 * i,
                "end_frame": 10 * i + 19,
                "fps": 30,
                "width": 160,
                "height": 90,
                "duration_s": duration_s,
                "features": feats,
            }
        )
    manifest = {
        "schema_version": 1,
        "created_at": "2026-12-12T00:00:00+00:00",
        "renderer": {"version": "test", "settings": {"seconds": duration_s, "fps": 30}},
        "clips": clips,
    }
    path = folder / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1))
    return path


@pytest.fixture(name="write_manifest")
def _write_manifest_fixture() -> Callable[..., Path]:
    return write_manifest


@pytest.fixture
def import_clips(engine: Engine) -> Callable[[Path], ImportReport]:
    def run(manifest: Path) -> ImportReport:
        with Session(engine) as session:
            return import_manifest(session, manifest)

    return run


@pytest.fixture
def imported_clips(tmp_path: Path, import_clips: Callable[[Path], ImportReport]) -> list[str]:
    import_clips(write_manifest(tmp_path / "clips", 4))
    return [f"clip-{i:03d}" for i in range(4)]


@dataclass(frozen=True)
class LiveServer:
    url: str
    settings: Settings
    port: int = 0

    @property
    def admin_token(self) -> str:
        assert self.settings.admin_token is not None
        return self.settings.admin_token.get_secret_value()


@pytest.fixture
def live_server(make_settings: Callable[..., Settings]) -> Iterator[Callable[..., LiveServer]]:
    import socket
    import threading
    import time

    import uvicorn

    servers: list[tuple[uvicorn.Server, threading.Thread]] = []

    def start(**overrides: Any) -> LiveServer:
        settings = make_settings(**({"secure_cookies": False} | overrides))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        from app.server import HeaderTimeoutProtocol, uvicorn_options

        protocol = type(
            "LiveProtocol",
            (HeaderTimeoutProtocol,),
            {"header_timeout_s": settings.header_timeout_s},
        )
        # tdbm serve's own options (keep-alive, ...), with a protocol class of this server's
        # own, so that servers of different settings in one test do not share a timeout.
        options = uvicorn_options(settings.header_timeout_s) | {
            "http": protocol,
            "log_level": "warning",
        }
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, **options)
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        servers.append((server, thread))
        deadline = time.monotonic() + 30
        while not server.started:
            if time.monotonic() > deadline or not thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.05)
        return LiveServer(f"http://127.0.0.1:{port}", settings, port)

    yield start
    for server, thread in servers:
        server.should_exit = True
        thread.join(15)


@pytest.fixture(scope="session")
def h264_mp4(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s, 160×90, 30 fps H.264 (yuv420p, +faststart): a moving white square on grey."""
    import av

    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    fps, width, height, seconds = 30, 160, 90, 2
    with av.open(str(path), "w", options={"movflags": "+faststart"}) as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"preset": "ultrafast"}
        stream.codec_context.time_base = Fraction(1, fps)
        for i in range(fps * seconds):
            image = np.full((height, width, 3), 96, dtype=np.uint8)
            x = 4 + 2 * i
            image[30:60, x : x + 20] = 255
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts = i
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path
