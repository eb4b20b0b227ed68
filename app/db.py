"""Database engines, sessions and the migration check.

SQLite (the embedded default) is tuned for a survey served by several threads: WAL so readers
never block the writer and hold no lock, a busy timeout so writers queue instead of failing,
foreign keys on. Read transactions begin deferred (plain ``BEGIN``). A function that writes
calls :func:`begin_write` first, which opens its transaction with ``BEGIN IMMEDIATE``: the write
lock is taken up front, so a read-then-write transaction cannot fail with "database is locked"
when another writer commits between its read and its write. Within one process, writers first
queue on a Python lock shared by the engine's connections (:class:`_QueuedWriterConnection`):
SQLite's own busy handler waits by sleeping (1, 2, 5 … 100 ms), so under 50 concurrent writers
most of a request's time went to sleeping after the lock had long been free; a Python lock wakes
the next writer the moment the previous one commits. PostgreSQL (production) goes through
psycopg 3; :func:`begin_write` is a plain transaction there.

Pool size: the app never lets more requests in than ``Settings.max_concurrent_requests``
(app.web.limits), and each holds at most one connection, so the pool has that many
connections plus an overflow for the moments between a request's slot being freed and its
session being closed.

Only Alembic migrations create the schema (``tdbm db upgrade``); :func:`check_migrated` is what
makes the app refuse to start on an un-migrated database.
"""

from __future__ import annotations

import sqlite3
import threading
from collections import deque
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from analysis.errors import DatabaseNotMigratedError

__all__ = [
    "MIGRATIONS_DIR",
    "DatabaseNotMigratedError",
    "alembic_config",
    "begin_write",
    "check_migrated",
    "downgrade",
    "make_engine",
    "make_sessionmaker",
    "redact_url",
    "upgrade",
]

REPO_DIR = Path(__file__).resolve().parents[1]
MIGRATIONS_DIR = REPO_DIR / "migrations"

#: Execution option marking a connection's next transaction as a writer (see begin_write).
WRITE_OPTION = "tdbm_write"

#: How long a SQLite writer waits for the lock before giving up [ms].
SQLITE_BUSY_TIMEOUT_MS = 30_000


def redact_url(url: str) -> str:
    """The URL with any password hidden, for messages and logs."""
    return make_url(url).render_as_string(hide_password=True)


def _normalise_url(url: str) -> str:
    # "postgresql://" alone would pick psycopg2, which is not installed: psycopg 3 is the driver.
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed.render_as_string(hide_password=False)


class _FifoLock:
    """A lock handed to its waiters in arrival order.

    ``threading.Lock`` lets whichever thread the scheduler wakes first take it, so under 50
    writers a few waited seconds while others went round several times (the p99 of a response).
    Here the releasing thread hands the lock to the longest waiter.
    """

    def __init__(self) -> None:
        self._guard = threading.Lock()
        self._held = False
        self._waiters: deque[threading.Event] = deque()

    def acquire(self, timeout: float) -> bool:
        with self._guard:
            if not self._held:
                self._held = True
                return True
            turn = threading.Event()
            self._waiters.append(turn)
        if turn.wait(timeout):
            return True
        with self._guard:
            if turn.is_set():  # handed over just as the wait ran out
                return True
            self._waiters.remove(turn)
            return False

    def release(self) -> None:
        with self._guard:
            if self._waiters:
                self._waiters.popleft().set()  # still held: now by the next in line
            else:
                self._held = False


class _QueuedWriterConnection(sqlite3.Connection):
    """A pysqlite connection whose write transactions queue on :attr:`write_lock`.

    Subclassed once per engine (see :func:`make_engine`), so every connection of one engine
    shares one lock; the lock is released when the transaction ends (commit, rollback, close).
    """

    write_lock: _FifoLock
    _holds_write_lock = False

    def begin_immediate(self) -> None:
        if not self.write_lock.acquire(timeout=SQLITE_BUSY_TIMEOUT_MS / 1000):
            raise sqlite3.OperationalError(
                f"database is locked: no write turn within {SQLITE_BUSY_TIMEOUT_MS / 1000:g} s"
            )
        self._holds_write_lock = True
        try:
            self.execute("BEGIN IMMEDIATE")
        except BaseException:
            self._release_write_lock()
            raise

    def _release_write_lock(self) -> None:
        if self._holds_write_lock:
            self._holds_write_lock = False
            self.write_lock.release()

    def commit(self) -> None:
        try:
            super().commit()
        finally:
            self._release_write_lock()

    def rollback(self) -> None:
        try:
            super().rollback()
        finally:
            self._release_write_lock()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self._release_write_lock()


def make_engine(url: str, *, pool_size: int = 5, **kwargs: Any) -> Engine:
    """An engine for ``url`` with this project's SQLite pragmas or PostgreSQL pool settings.

    ``pool_size`` connections stay open, and as many again may be opened for a moment
    (module docstring).
    """
    url = _normalise_url(url)
    kwargs.setdefault("pool_size", pool_size)
    kwargs.setdefault("max_overflow", pool_size)
    kwargs.setdefault("pool_timeout", 30)
    if url.startswith("sqlite"):
        if ":memory:" in url or url in ("sqlite://", "sqlite+pysqlite://"):
            for key in ("pool_size", "max_overflow", "pool_timeout"):
                kwargs.pop(key)
        # A subclass per engine: its connections share this engine's lock, and only theirs.
        factory = type(
            "_EngineWriterConnection", (_QueuedWriterConnection,), {"write_lock": _FifoLock()}
        )
        engine = create_engine(
            url,
            connect_args={"check_same_thread": False, "timeout": 30, "factory": factory},
            **kwargs,
        )

        @event.listens_for(engine, "connect")
        def _sqlite_on_connect(dbapi_connection: Any, _record: Any) -> None:
            # Hand transaction control to SQLAlchemy's "begin" event below (pysqlite's own
            # implicit BEGIN is deferred, which is what can deadlock read-then-write).
            dbapi_connection.isolation_level = None
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys=ON")
            # FULL: a committed response survives a power cut too (NORMAL in WAL mode may
            # lose the last commits); the cost is one more fsync per write, fine for a survey.
            cursor.execute("PRAGMA synchronous=FULL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_on_begin(connection: Any) -> None:
            if connection.get_execution_options().get(WRITE_OPTION):
                connection.connection.dbapi_connection.begin_immediate()
            else:
                connection.exec_driver_sql("BEGIN")

        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(url, **kwargs)


def begin_write(session: Session) -> None:
    """Start ``session``'s next transaction as a write transaction.

    On SQLite this is ``BEGIN IMMEDIATE``: the write lock is taken (waiting up to the busy
    timeout) before the first read, so a read-then-write transaction can never fail with
    "database is locked" because another writer committed after its read. On PostgreSQL it
    is an ordinary transaction. Call it first in every function that writes; any transaction
    the session still has open (a read) is committed first.
    """
    if session.in_transaction():
        session.commit()
    session.connection(execution_options={WRITE_OPTION: True})


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded objects usable after commit (responses are built after it)."""
    return sessionmaker(bind=engine, expire_on_commit=False)


def alembic_config(url: str) -> Config:
    """An Alembic configuration for ``url`` pointing at this repository's ``migrations/``."""
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # configparser interpolation: a literal '%' in a password must be doubled.
    config.set_main_option("sqlalchemy.url", _normalise_url(url).replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Apply migrations up to ``revision`` (``tdbm db upgrade``)."""
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Revert migrations down to ``revision`` (``tdbm db downgrade``)."""
    command.downgrade(alembic_config(url), revision)


def head_revision() -> str:
    script = ScriptDirectory.from_config(alembic_config("sqlite://"))
    head = script.get_current_head()
    assert head is not None, "migrations/versions holds no revision"
    return head


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def check_migrated(engine: Engine) -> None:
    """Raise :class:`DatabaseNotMigratedError` unless the schema is at the head revision."""
    try:
        current = current_revision(engine)
    except Exception as exc:  # an unreachable server is as fatal as a missing schema
        raise DatabaseNotMigratedError(
            f"cannot open the database {redact_url(str(engine.url))}: {exc}"
        ) from exc
    head = head_revision()
    if current != head:
        state = "has no schema" if current is None else f"is at revision {current}"
        raise DatabaseNotMigratedError(
            f"the database {redact_url(str(engine.url))} {state}, but this version of the app "
            f"needs revision {head}. Run `tdbm db upgrade` (with the same TDBM_DATABASE_URL) "
            "before starting the app."
        )
