"""The fast path of ``tdbm db upgrade``: revisions read without SQLAlchemy or Alembic agree
with Alembic's own answers, and every doubt falls back to Alembic."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from app import db
from app.revision import RevisionUnknown, at_head, head_revision, redact, stored_revision


def test_head_is_alembics_head() -> None:
    assert head_revision() == db.head_revision()


def _versions(folder: Path, pairs: list[tuple[str, str | None]]) -> Path:
    folder.mkdir()
    for i, (rev, down) in enumerate(pairs):
        (folder / f"{i:04d}_{rev}.py").write_text(
            f'"""{rev}"""\nrevision = {rev!r}\ndown_revision: str | None = {down!r}\n'
        )
    return folder


def test_head_of_a_chain_written_out_of_order(tmp_path: Path) -> None:
    folder = _versions(tmp_path / "v", [("c", "b"), ("a", None), ("b", "a")])
    assert head_revision(folder) == "c"


@pytest.mark.parametrize(
    "pairs",
    [[("a", None), ("b", "a"), ("c", "a")], [("a", "a")]],
    ids=["two heads", "no head"],
)
def test_anything_but_one_head_is_unknown(tmp_path: Path, pairs) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RevisionUnknown, match="heads"):
        head_revision(_versions(tmp_path / "v", pairs))


def test_a_computed_revision_id_is_unknown(tmp_path: Path) -> None:
    folder = tmp_path / "v"
    folder.mkdir()
    (folder / "x.py").write_text('revision = "a" + "b"\ndown_revision = None\n')
    with pytest.raises(RevisionUnknown, match="not a literal"):
        head_revision(folder)


def test_stored_revision_on_both_backends_is_head(db_url: str) -> None:
    assert stored_revision(db_url) == head_revision()
    assert at_head(db_url)


def test_sqlite_without_schema_and_behind_head(tmp_path: Path) -> None:
    missing = tmp_path / "none.db"
    assert stored_revision(f"sqlite:///{missing}") is None
    assert not missing.exists()  # read-only: the fast path creates no file
    empty = tmp_path / "empty.db"
    sqlite3.connect(empty).close()
    assert stored_revision(f"sqlite:///{empty}") is None
    old = f"sqlite:///{tmp_path / 'old.db'}"
    db.upgrade(old, "0001_initial")
    assert stored_revision(old) == "0001_initial"
    assert not at_head(old)
    db.upgrade(old)
    assert at_head(old)


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:", "mysql://u@h/d", "not a url"])
def test_urls_without_a_fast_path_are_unknown(url: str) -> None:
    with pytest.raises(RevisionUnknown):
        stored_revision(url)
    assert not at_head(url)


def test_an_unreachable_postgres_is_unknown() -> None:
    # port 1 on loopback: nothing listens; the connection is refused at once
    assert not at_head("postgresql+psycopg://u@127.0.0.1:1/d")


def test_redact_hides_only_the_password() -> None:
    assert (
        redact("postgresql+psycopg://me:s3%40cr:t@db:5432/x")
        == "postgresql+psycopg://me:***@db:5432/x"
    )
    assert redact("postgresql://me@db/x") == "postgresql://me@db/x"
    assert redact("sqlite:////tmp/a.db") == "sqlite:////tmp/a.db"
