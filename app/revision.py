"""The schema revision, read without SQLAlchemy or Alembic: the fast path of ``tdbm db upgrade``.

A deployment runs ``tdbm db upgrade`` at every start, and nearly always the database is at the
head revision already. Importing SQLAlchemy and Alembic to find that out costs about a second
here (most of the command's time); the migration files and the ``alembic_version`` table answer
it with the standard library (``ast``, ``sqlite3``) or psycopg alone. Whenever this module cannot
be sure — several heads, a file it cannot parse, an unreachable server, a URL it does not know —
it says so (:class:`RevisionUnknown`) and the caller runs Alembic as before, so the fast path
can only skip work that Alembic would also have skipped.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

__all__ = ["RevisionUnknown", "at_head", "head_revision", "redact", "stored_revision"]

VERSIONS_DIR = Path(__file__).resolve().parent.parent / "migrations" / "versions"


class RevisionUnknown(Exception):
    """The fast path cannot tell; Alembic must decide."""


def _assignments(path: Path) -> dict[str, object]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: dict[str, object] = {}
    for node in tree.body:
        target = None
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target, value = node.targets[0], node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            target, value = node.target, node.value
        if isinstance(target, ast.Name) and target.id in ("revision", "down_revision"):
            try:
                found[target.id] = ast.literal_eval(value)
            except ValueError:
                raise RevisionUnknown(f"{path.name}: {target.id} is not a literal") from None
    return found


def head_revision(versions_dir: Path = VERSIONS_DIR) -> str:
    """The one revision no migration names as its ``down_revision``."""
    revisions: set[str] = set()
    parents: set[str] = set()
    for path in sorted(versions_dir.glob("*.py")):
        values = _assignments(path)
        rev = values.get("revision")
        if not isinstance(rev, str):
            raise RevisionUnknown(f"{path.name}: no revision id")
        revisions.add(rev)
        down = values.get("down_revision")
        if isinstance(down, str):
            parents.add(down)
        elif isinstance(down, tuple | list):
            parents.update(str(d) for d in down)
    heads = revisions - parents
    if len(heads) != 1:
        raise RevisionUnknown(f"migrations have {len(heads)} heads: {sorted(heads)}")
    return heads.pop()


def stored_revision(url: str) -> str | None:
    """``alembic_version.version_num`` of the database at ``url``; None when it has no schema.

    Reads SQLite files with :mod:`sqlite3` (read-only) and PostgreSQL with psycopg.
    """
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise RevisionUnknown(f"not a database URL: {url!r}")
    driver = scheme.split("+")[0]
    if driver == "sqlite":
        return _sqlite_revision(rest)
    if driver in ("postgresql", "postgres"):
        return _postgres_revision("postgresql://" + rest)
    raise RevisionUnknown(f"no fast path for {driver!r}")


def _sqlite_revision(rest: str) -> str | None:
    import sqlite3

    path = rest[1:] if rest.startswith("/") else rest  # sqlite:///rel, sqlite:////abs
    if not path or path == ":memory:" or "?" in path:
        raise RevisionUnknown("in-memory or parameterised SQLite URL")
    if not Path(path).is_file():
        return None
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
        try:
            has_table = conn.execute(
                "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'alembic_version'"
            ).fetchone()
            rows = (
                conn.execute("SELECT version_num FROM alembic_version").fetchall()
                if has_table
                else []
            )
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise RevisionUnknown(f"SQLite: {exc}") from None
    return _one(rows)


def _postgres_revision(conninfo: str) -> str | None:
    try:
        import psycopg
    except ImportError:
        raise RevisionUnknown("psycopg is not installed") from None
    try:
        with psycopg.connect(conninfo, connect_timeout=5) as conn:
            exists = conn.execute("SELECT to_regclass('alembic_version')").fetchone()
            if exists is None or exists[0] is None:
                return None
            rows = conn.execute("SELECT version_num FROM alembic_version").fetchall()
    except psycopg.Error as exc:
        raise RevisionUnknown(f"PostgreSQL: {exc}") from None
    return _one(rows)


def _one(rows: list[tuple[object, ...]]) -> str | None:
    if not rows:
        return None
    if len(rows) > 1:
        raise RevisionUnknown(f"alembic_version holds {len(rows)} rows (branches)")
    return str(rows[0][0])


def redact(url: str) -> str:
    """``url`` with its password shown as ``***`` (as SQLAlchemy renders it)."""
    return re.sub(r"^([^:/]+://[^:/@]*):[^@]*@", r"\1:***@", url)


def at_head(url: str) -> bool:
    """True only when the database at ``url`` is certainly at the head revision."""
    try:
        return stored_revision(url) == head_revision()
    except RevisionUnknown:
        return False
