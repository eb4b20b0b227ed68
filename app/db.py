"""Database engines, sessions and the migration check.

SQLite (the embedded default) is tuned for a survey served by several threads: WAL so readers
never block the writer, a busy timeout so writers queue instead of failing, foreign keys on, and
every transaction opened with ``BEGIN IMMEDIATE`` so a read-then-write transaction can never hit
SQLite's "database is locked" upgrade deadlock (it waits for the write lock up front instead).
PostgreSQL (production) goes through psycopg 3.

Only Alembic migrations create the schema (``tdbm db upgrade``); :func:`check_migrated` is what
makes the app refuse to start on an un-migrated database.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

__all__ = [
    "MIGRATIONS_DIR",
    "DatabaseNotMigratedError",
    "alembic_config",
    "check_migrated",
    "downgrade",
    "make_engine",
    "make_sessionmaker",
    "redact_url",
    "upgrade",
]

REPO_DIR = Path(__file__).resolve().parents[1]
MIGRATIONS_DIR = REPO_DIR / "migrations"

#: How long a SQLite writer waits for the lock before giving up [ms].
SQLITE_BUSY_TIMEOUT_MS = 30_000


class DatabaseNotMigratedError(RuntimeError):
    """Raised when the database schema is missing or not at the latest Alembic revision."""


def redact_url(url: str) -> str:
    """The URL with any password hidden, for messages and logs."""
    return make_url(url).render_as_string(hide_password=True)


def _normalise_url(url: str) -> str:
    # "postgresql://" alone would pick psycopg2, which is not installed: psycopg 3 is the driver.
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed.render_as_string(hide_password=False)


def make_engine(url: str, **kwargs: Any) -> Engine:
    """An engine for ``url`` with this project's SQLite pragmas or PostgreSQL pool settings."""
    url = _normalise_url(url)
    if url.startswith("sqlite"):
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": 30}, **kwargs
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
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_on_begin(connection: Any) -> None:
            connection.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    kwargs.setdefault("pool_pre_ping", True)
    kwargs.setdefault("pool_size", 10)
    kwargs.setdefault("max_overflow", 20)
    return create_engine(url, **kwargs)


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
