"""Only migrations create the schema: upgrade from empty, match the models, downgrade clean."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from app.db import DatabaseNotMigratedError, downgrade, make_engine, upgrade
from app.main import create_app
from app.models import Base
from app.settings import Settings

TABLES = {
    "clips",
    "participants",
    "assignments",
    "responses",
    "playback_events",
    "fits",
    "fit_figures",
    "practice_views",
    "admin_sessions",
}


def _fresh_url(request: pytest.FixtureRequest, tmp_path: Path, backend: str) -> str:
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'fresh.db'}"
    from tests.app.conftest import _create_postgres_database

    url, drop = _create_postgres_database()
    request.addfinalizer(drop)
    return url


@pytest.mark.parametrize(
    "backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)]
)
def test_upgrade_from_empty_matches_models_then_downgrade_drops_all(
    request: pytest.FixtureRequest, tmp_path: Path, backend: str
) -> None:
    url = _fresh_url(request, tmp_path, backend)
    engine = make_engine(url)
    try:
        assert set(inspect(engine).get_table_names()) == set()
        upgrade(url)
        assert set(inspect(engine).get_table_names()) == TABLES | {"alembic_version"}
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == []
        columns = {c["name"] for c in inspect(engine).get_columns("responses")}
        assert {
            "aggressive",
            "reckless",
            "threatening",
            "careful",
            "cautious",
            "timid",
            "following",
            "preceding",
            "adjacent",
            "far",
            "watched_s",
        } <= columns
        downgrade(url)
        assert set(inspect(engine).get_table_names()) == {"alembic_version"}
        upgrade(url)  # and back up again from the downgraded state
        assert set(inspect(engine).get_table_names()) >= TABLES
    finally:
        engine.dispose()


def test_app_refuses_unmigrated_database(tmp_path: Path) -> None:
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'empty.db'}", admin_token="t" * 32)
    with pytest.raises(DatabaseNotMigratedError, match="tdbm db upgrade"):
        create_app(settings)


def test_app_refuses_to_start_without_admin_token(db_url: str, engine: Any) -> None:
    from app.main import ConfigurationError

    with pytest.raises(ConfigurationError, match="TDBM_ADMIN_TOKEN"):
        create_app(Settings(database_url=db_url, admin_token=None))


def test_demo_mode_generates_and_prints_a_token(
    db_url: str, engine: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    app = create_app(Settings(database_url=db_url, admin_token=None, demo=True))
    token = app.state.admin_token
    assert len(token) >= 24 and token in capsys.readouterr().err
