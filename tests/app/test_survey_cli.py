"""`tdbm db upgrade|downgrade`, `tdbm clips import`, and `tdbm serve` refusing bad set-ups."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import inspect
from typer.testing import CliRunner

from app.cli import cli
from app.db import make_engine
from app.settings import get_settings


@pytest.fixture
def env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("TDBM_DATABASE_URL", url)
    monkeypatch.setenv("TDBM_ADMIN_TOKEN", "cli-token-" + "x" * 32)
    get_settings.cache_clear()
    yield url
    get_settings.cache_clear()


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_db_upgrade_then_downgrade(env: str) -> None:
    runner = CliRunner()
    result = runner.invoke(cli, ["db", "upgrade"])
    assert result.exit_code == 0, result.output
    assert {"clips", "responses", "fits"} <= _tables(env)
    refused = runner.invoke(cli, ["db", "downgrade"])
    assert refused.exit_code == 1 and "--yes" in refused.output
    assert "responses" in _tables(env)
    result = runner.invoke(cli, ["db", "downgrade", "--yes"])
    assert result.exit_code == 0, result.output
    assert _tables(env) == {"alembic_version"}


def test_clips_import_reports_counts_and_errors(
    env: str, tmp_path: Path, write_manifest: Any
) -> None:
    runner = CliRunner()
    manifest = write_manifest(tmp_path / "clips", 3)
    before = runner.invoke(cli, ["clips", "import", str(manifest)])
    assert before.exit_code == 1 and "tdbm db upgrade" in before.output
    runner.invoke(cli, ["db", "upgrade"])
    result = runner.invoke(cli, ["clips", "import", str(manifest)])
    assert result.exit_code == 0, result.output
    assert "3 added, 0 updated, 0 unchanged, 0 deactivated" in result.output
    data = json.loads(manifest.read_text())
    data["clips"][1]["duration_s"] = "long"
    manifest.write_text(json.dumps(data))
    bad = runner.invoke(cli, ["clips", "import", str(manifest)])
    assert bad.exit_code == 1
    assert "clips[1] ('clip-001').duration_s" in bad.output
    assert "Traceback" not in bad.output


def test_serve_refuses_unmigrated_database(env: str) -> None:
    result = CliRunner().invoke(cli, ["serve", "--port", "1"])
    assert result.exit_code == 1
    assert "has no schema" in result.output and "tdbm db upgrade" in result.output


def test_serve_refuses_without_admin_token(env: str, monkeypatch: pytest.MonkeyPatch) -> None:
    CliRunner().invoke(cli, ["db", "upgrade"])
    monkeypatch.delenv("TDBM_ADMIN_TOKEN")
    get_settings.cache_clear()
    result = CliRunner().invoke(cli, ["serve", "--port", "1"])
    assert result.exit_code == 1 and "TDBM_ADMIN_TOKEN is not set" in result.output


@pytest.mark.parametrize("token", ["x", "0123456789" * 3 + "1"])
def test_serve_refuses_a_weak_admin_token(
    env: str, monkeypatch: pytest.MonkeyPatch, token: str
) -> None:
    CliRunner().invoke(cli, ["db", "upgrade"])
    monkeypatch.setenv("TDBM_ADMIN_TOKEN", token)
    get_settings.cache_clear()
    result = CliRunner().invoke(cli, ["serve", "--port", "1"])
    assert result.exit_code == 1
    assert f"TDBM_ADMIN_TOKEN is {len(token)} characters long" in result.output
    assert "at least 32" in result.output and "Traceback" not in result.output


def test_serve_refuses_a_bad_clips_dir_in_one_line(
    env: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    CliRunner().invoke(cli, ["db", "upgrade"])
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text('{"schema_version": 1, "clips": [{}]}')
    monkeypatch.setenv("TDBM_CLIPS_DIR", str(tmp_path / "bad"))
    get_settings.cache_clear()
    result = CliRunner().invoke(cli, ["serve", "--port", "1"])
    assert result.exit_code == 1
    assert "clips[0] (None).clip_id: Field required" in result.output
    assert "Traceback" not in result.output
