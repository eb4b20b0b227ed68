"""``tdbm serve``, ``tdbm db upgrade|downgrade``, ``tdbm clips import``, ``tdbm simulate-raters``.

Also :func:`serve_demo`, which ``tdbm demo`` calls: migrate, import the demo clips, print the
admin token and the survey link, serve on 127.0.0.1:8000.
"""

from __future__ import annotations

import secrets
import socket
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from app.commands.common import fail, listen_or_fail

if TYPE_CHECKING:
    import pandas as pd

    from app.settings import Settings

__all__ = ["commands", "serve_demo"]


def _build_app(settings: Settings, *, prewarm: bool = False):  # type: ignore[no-untyped-def]
    from app.db import DatabaseNotMigratedError
    from app.main import ConfigurationError, create_app

    try:
        return create_app(settings, prewarm=prewarm)
    except (DatabaseNotMigratedError, ConfigurationError) as exc:
        fail(str(exc), code=1)


def _run(
    settings: Settings,
    host: str,
    port: int,
    workers: int = 1,
    *,
    sock: socket.socket | None = None,
) -> None:
    """Serve on ``sock`` when the caller holds the port already, else on ``host:port``."""
    from app.server import serve
    from app.services.clips import ManifestError

    try:
        app = _build_app(settings, prewarm=workers == 1)  # also checks the set-up, clearly
        # Then the port, before the clips or anything that prints: a taken one is the only line.
        sock = sock if sock is not None else listen_or_fail(host, port)
        if settings.clips_dir is not None:
            # Import here first so a bad manifest is a one-line error, not a start-up traceback
            # from uvicorn; the app's own start-up import then finds every clip unchanged.
            from app.services.clips import import_manifest

            try:
                with app.state.sessionmaker() as session:
                    report = import_manifest(session, settings.clips_dir / "manifest.json")
            except ManifestError as exc:
                fail(str(exc), code=1)
            finally:
                app.state.engine.dispose()
            typer.echo(f"{report.manifest}: {report.total} clips ({report.added} new)")
        try:
            # With several workers each process builds its own app from the TDBM_* environment;
            # the app is stateless behind the database, so they share nothing else (DESIGN §9).
            serve(app, sock=sock, workers=workers, header_timeout_s=settings.header_timeout_s)
        except ManifestError as exc:  # raised from the start-up import of TDBM_CLIPS_DIR
            fail(str(exc), code=1)
    finally:
        # Closed whichever way this ends (a failed check, Ctrl-C), the caller's socket too.
        if sock is not None:
            sock.close()


def serve_demo(
    clips_dir: Path | None,
    host: str = "127.0.0.1",
    port: int = 8000,
    *,
    sock: socket.socket | None = None,
) -> None:
    """Migrate the (default SQLite) database, import ``clips_dir``, print links, serve.

    Uses the environment's settings with demo mode on; an admin token is generated unless
    ``TDBM_ADMIN_TOKEN`` is set. Serves on ``sock`` when the caller took the port already
    (``tdbm demo`` does, before its long work), else on ``host:port``. Blocks until the server
    is stopped (Ctrl-C).
    """
    from app.db import redact_url, upgrade
    from app.settings import get_settings

    base = get_settings()
    token = base.admin_token.get_secret_value() if base.admin_token else secrets.token_urlsafe(32)
    settings = base.model_copy(
        update={"demo": True, "admin_token": base.admin_token or _secret(token)}
    )
    if clips_dir is not None:
        settings = settings.model_copy(update={"clips_dir": Path(clips_dir)})
    upgrade(settings.database_url)
    # localhost rather than 127.0.0.1 in links: browsers treat it as a secure context, so the
    # dashboard's Secure cookie is accepted over plain http.
    shown = "localhost" if host in ("127.0.0.1", "0.0.0.0") else host
    typer.echo(
        f"TDBM survey demo\n"
        f"  database:     {redact_url(settings.database_url)}\n"
        f"  clips:        {settings.clips_dir or '(none)'}\n"
        f"  survey link:  http://{shown}:{port}/survey/start\n"
        f"  (as Prolific sends it: http://{shown}:{port}/survey/start?PROLIFIC_PID=demo-1"
        "&STUDY_ID=demo&SESSION_ID=s1 ; the same link again resumes)\n"
        f"  dashboard:    http://{shown}:{port}/dashboard\n"
        f"  admin token:  {token}\n"
        f"  API docs:     http://{shown}:{port}/docs\n"
    )
    _run(settings, host, port, sock=sock)


def _secret(value: str):  # type: ignore[no-untyped-def]
    from pydantic import SecretStr

    return SecretStr(value)


commands = typer.Typer()
db = typer.Typer(help="Database schema (Alembic migrations).", no_args_is_help=True)
clips = typer.Typer(help="Survey clips.", no_args_is_help=True)
commands.add_typer(db, name="db")
commands.add_typer(clips, name="clips")


@commands.command("serve")
def serve_command(
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    workers: Annotated[
        int,
        typer.Option(
            min=1,
            help="uvicorn worker processes (PostgreSQL; each has its own pool of "
            "TDBM_MAX_CONCURRENT_REQUESTS connections). They stop when the master does, "
            "even if it is killed.",
        ),
    ] = 1,
    socket_fd: Annotated[
        int | None,
        typer.Option(
            hidden=True,
            help="Serve on this inherited listening socket instead of binding --host/--port "
            "(tdbm study: it holds the port from its check to the serving, so no other "
            "program can take it in between).",
        ),
    ] = None,
) -> None:
    """Serve the survey, dashboard and REST API (settings from TDBM_* variables)."""
    from app.settings import get_settings

    sock = None if socket_fd is None else socket.socket(fileno=socket_fd)
    _run(get_settings(), host, port, workers, sock=sock)


@db.command("upgrade")
def db_upgrade(
    revision: Annotated[str, typer.Argument(help="Target revision.")] = "head",
) -> None:
    """Create or update the schema of TDBM_DATABASE_URL to the latest migration."""
    from app.revision import at_head, redact
    from app.settings import get_settings

    url = get_settings().database_url
    # Nearly every run finds the schema at head: say so without importing SQLAlchemy and
    # Alembic (app/revision.py); anything else goes through Alembic.
    if revision == "head" and at_head(url):
        typer.echo(f"{redact(url)} is at revision head (already)")
        return
    from app.db import redact_url, upgrade

    upgrade(url, revision)
    typer.echo(f"{redact_url(url)} is at revision {revision}")


@db.command("downgrade")
def db_downgrade(
    revision: Annotated[
        str, typer.Argument(help="Target revision (base = drop everything).")
    ] = "base",
    yes: Annotated[
        bool, typer.Option("--yes", help="Confirm: downgrading to base drops data.")
    ] = False,
) -> None:
    """Revert migrations (to base: drops every table and its data)."""
    from app.db import downgrade, redact_url
    from app.settings import get_settings

    url = get_settings().database_url
    if revision == "base" and not yes:
        fail(
            f"downgrading {redact_url(url)} to base deletes all data; add --yes to confirm",
            code=1,
        )
    downgrade(url, revision)
    typer.echo(f"{redact_url(url)} is at revision {revision}")


@clips.command("import")
def clips_import(
    manifest: Annotated[Path, typer.Argument(help="DIR/manifest.json written by `tdbm render`.")],
) -> None:
    """Insert or update the clips of a renderer manifest."""
    from sqlalchemy.orm import Session

    from app.db import DatabaseNotMigratedError, check_migrated, make_engine
    from app.services.clips import ManifestError, import_manifest
    from app.settings import get_settings

    engine = make_engine(get_settings().database_url)
    try:
        check_migrated(engine)
        with Session(engine) as session:
            report = import_manifest(session, manifest)
    except (ManifestError, DatabaseNotMigratedError) as exc:
        fail(str(exc), code=1)
    finally:
        engine.dispose()
    typer.echo(
        f"{report.manifest}: {report.added} added, {report.updated} updated, "
        f"{report.unchanged} unchanged, {report.deactivated} deactivated"
    )


@commands.command("simulate-raters")
def simulate_raters_cmd(
    url: Annotated[str, typer.Option(help="Base URL of a running app, e.g. http://127.0.0.1:8000")],
    participants: Annotated[int, typer.Option(min=1, help="How many simulated participants.")],
    answer_from: Annotated[
        str,
        typer.Option(
            help="Where answers come from: 'model' (a feature model's predictions plus noise) "
            "or 'type' (the clip target's SUMO driver type and parameters through the "
            "perception model, docs/survey.md; needs --types)."
        ),
    ] = "model",
    types: Annotated[
        Path | None, typer.Option(help="'type' mode: the .types.csv of the clips' traffic.")
    ] = None,
    model: Annotated[
        str, typer.Option(help="'model' mode: the rating model (paper-2018).")
    ] = "paper-2018",
    noise: Annotated[
        float,
        typer.Option(min=0.0, help="'model' mode: std of Gaussian noise on scores [scale points]."),
    ] = 0.5,
    seed: Annotated[
        int, typer.Option(help="Seed of the answers and of the participants' styles.")
    ] = 0,
    workers: Annotated[
        int, typer.Option(min=1, help="Participants taking the survey at once.")
    ] = 4,
    admin_token: Annotated[
        str | None,
        typer.Option(envvar="TDBM_ADMIN_TOKEN", help="Researcher token (reads the clips)."),
    ] = None,
) -> None:
    """Programs that take the survey over HTTP like participants (create, next, respond)."""
    from app.services.simulate import ANSWER_FROM, RaterSimulationError, simulate_raters

    if not admin_token:
        fail("--admin-token (or TDBM_ADMIN_TOKEN) is needed to read the clips", code=1)
    if answer_from not in ANSWER_FROM:
        fail(f"--answer-from must be one of {list(ANSWER_FROM)}; got {answer_from!r}", code=2)
    table = _driver_types(types) if answer_from == "type" else None
    try:
        report = simulate_raters(
            url,
            participants,
            admin_token=admin_token,
            answer_from=answer_from,
            model=model,
            noise=noise,
            types=table,
            seed=seed,
            workers=workers,
        )
    except RaterSimulationError as exc:
        fail(str(exc), code=1)
    typer.echo(
        f"{report.participants} participants, {report.responses} responses stored, "
        f"{report.completed} completed"
    )
    if report.completed != report.participants:
        sys.exit(1)


def _driver_types(types: Path | None) -> pd.DataFrame:
    """'type' mode's table of the clips' driver types, or a one-line error."""
    if types is None:
        fail("--answer-from type needs --types FILE.types.csv", code=2)
    from analysis.simulation import read_driver_types
    from analysis.tracks import TrackDataError

    try:
        return read_driver_types(types)
    except TrackDataError as exc:
        fail(str(exc), code=1)
