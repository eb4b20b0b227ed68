"""The web app factory: ``create_app(settings) -> FastAPI``.

Start-up refuses, with a message saying what to do, when the database is not migrated or when
no admin token is configured outside demo mode. Clips in ``TDBM_CLIPS_DIR`` are imported when
the app starts serving (idempotent, so several workers may do it).
"""

from __future__ import annotations

import logging
import secrets
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from app.api import admin, fits, planner
from app.api import survey as survey_api
from app.db import REPO_DIR, check_migrated, make_engine, make_sessionmaker
from app.services.clips import import_manifest
from app.services.survey import InvalidResponseError, SurveyError
from app.settings import Settings, get_settings

__all__ = ["API_PREFIX", "ConfigurationError", "STATIC_DIR", "create_app"]

log = logging.getLogger("tdbm.app")

API_PREFIX = "/api/v1"
STATIC_DIR = REPO_DIR / "static"


class ConfigurationError(RuntimeError):
    """Raised by :func:`create_app` when the settings cannot run a study (e.g. no admin token)."""


def _admin_token(settings: Settings) -> str:
    if settings.admin_token is not None:
        return settings.admin_token.get_secret_value()
    if not settings.demo:
        raise ConfigurationError(
            "TDBM_ADMIN_TOKEN is not set: the researcher routes and dashboard need it. Set it "
            "to a long random string (e.g. `python -c 'import secrets; "
            "print(secrets.token_urlsafe(32))'`), or set TDBM_DEMO=1 to have one generated."
        )
    token = secrets.token_urlsafe(24)
    print(f"TDBM demo mode: admin token for this run is {token}", file=sys.stderr, flush=True)
    return token


def _validation_detail(exc: RequestValidationError) -> list[dict[str, Any]]:
    # FastAPI's errors already carry `loc`; add a dotted `field` so the name is plain to read.
    out = []
    for error in exc.errors():
        loc = [str(p) for p in error.get("loc", ()) if p not in ("body", "query", "path")]
        out.append(
            {
                "field": ".".join(loc),
                "loc": list(error.get("loc", ())),
                "msg": error.get("msg"),
                "type": error.get("type"),
            }
        )
    return out


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app for ``settings`` (default: :func:`app.settings.get_settings`)."""
    settings = settings or get_settings()
    admin_token = _admin_token(settings)
    engine = make_engine(settings.database_url)
    try:
        check_migrated(engine)
    finally:
        # Close the checking connection now: an app built but never served (a script, a
        # test) then holds no open connection; requests reopen the pool lazily.
        engine.dispose()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.clips_dir is not None:
            with app.state.sessionmaker() as session:
                report = import_manifest(session, settings.clips_dir / "manifest.json")
            log.info(
                "clips from %s: %d added, %d updated, %d unchanged, %d deactivated",
                report.manifest,
                report.added,
                report.updated,
                report.unchanged,
                report.deactivated,
            )
        yield
        engine.dispose()

    app = FastAPI(
        title="TDBM survey and analysis",
        version="0.1.0",
        description="Survey of driver behaviour ratings, mapping fits and planner (DESIGN §10).",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.admin_token = admin_token
    app.state.engine = engine
    app.state.sessionmaker = make_sessionmaker(engine)

    @app.exception_handler(SurveyError)
    async def _survey_error(request: Request, exc: SurveyError) -> JSONResponse:
        if isinstance(exc, InvalidResponseError):
            detail: Any = [{"field": exc.field, "loc": ["body", exc.field], "msg": exc.detail}]
        else:
            detail = exc.detail
        return JSONResponse({"detail": detail}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_detail(exc)}, status_code=422)

    app.include_router(survey_api.router, prefix=API_PREFIX)
    app.include_router(admin.router, prefix=API_PREFIX)
    app.include_router(fits.router, prefix=API_PREFIX)
    app.include_router(planner.router, prefix=API_PREFIX)

    from app.web import dashboard, media, pages

    app.include_router(media.router)
    app.include_router(pages.router)
    app.include_router(dashboard.router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app
