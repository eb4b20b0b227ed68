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


@pytest.mark.parametrize(
    "backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)]
)
def test_survey_load_migration_fills_the_clip_loads_from_existing_rows(
    request: pytest.FixtureRequest, tmp_path: Path, backend: str
) -> None:
    from sqlalchemy import text

    url = _fresh_url(request, tmp_path, backend)
    upgrade(url, "0003_practice")  # the revision before 0002_survey_load
    engine = make_engine(url)
    try:
        clip = {
            "vehicle_id": 1,
            "source": "s",
            "start_frame": 0,
            "end_frame": 9,
            "fps": 30.0,
            "width": 16,
            "height": 9,
            "duration_s": 2.0,
            "video_path": "v",
            "features": "{}",
            "manifest_path": "m",
            "imported_at": "2026-01-01T00:00:00+00:00",
            "active": True,
        }
        who = {
            "token_hash": "0" * 64,
            "created_at": "2026-01-01T00:00:00+00:00",
            "completion_code": "C",
            "platform": "api",
            "seed": 0,
        }
        ratings = ", ".join(("1",) * 10)
        with engine.begin() as conn:
            for c in ("a", "b", "c"):
                conn.execute(
                    text(
                        "INSERT INTO clips (clip_id, vehicle_id, source, start_frame, end_frame, "
                        "fps, width, height, duration_s, video_path, features, manifest_path, "
                        "imported_at, active) VALUES (:clip_id, :vehicle_id, :source, "
                        ":start_frame, :end_frame, :fps, :width, :height, :duration_s, "
                        ":video_path, :features, :manifest_path, :imported_at, :active)"
                    ),
                    clip | {"clip_id": c},
                )
            for pid, done in (("p1", None), ("p2", "2026-01-01T01:00:00+00:00")):
                conn.execute(
                    text(
                        "INSERT INTO participants (id, token_hash, created_at, completed_at, "
                        "completion_code, platform, seed) VALUES (:id, :token_hash, "
                        ":created_at, :done, :completion_code, :platform, :seed)"
                    ),
                    who | {"id": pid, "done": done},
                )
            # p1 (unfinished) holds a and b and has rated a; p2 (finished) rated b and c.
            for pid, c, position in (
                ("p1", "a", 1),
                ("p1", "b", 2),
                ("p2", "b", 1),
                ("p2", "c", 2),
            ):
                conn.execute(
                    text(
                        "INSERT INTO assignments (participant_id, clip_id, position, created_at) "
                        "VALUES (:p, :c, :n, '2026-01-01T00:00:00+00:00')"
                    ),
                    {"p": pid, "c": c, "n": position},
                )
            for pid, c in (("p1", "a"), ("p2", "b"), ("p2", "c")):
                conn.execute(
                    text(
                        "INSERT INTO responses (participant_id, clip_id, created_at, watched_s, "
                        "aggressive, reckless, threatening, careful, cautious, timid, following, "
                        f"preceding, adjacent, far) VALUES (:p, :c, '2026-01-01T00:10:00+00:00', "
                        f"2.0, {ratings})"
                    ),
                    {"p": pid, "c": c},
                )
        upgrade(url)
        with engine.connect() as conn:
            loads = dict(conn.execute(text("SELECT clip_id, assignment_load FROM clips")).all())
        # a: one response; b: p2's response + p1's held, unrated assignment; c: one response.
        assert loads == {"a": 1, "b": 2, "c": 1}
    finally:
        engine.dispose()
