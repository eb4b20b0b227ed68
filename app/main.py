"""The web app factory: ``create_app(settings) -> FastAPI``.

Start-up refuses, with a message saying what to do, when the database is not migrated, when no
admin token is configured outside demo mode, or when the token is too short to be secret.
When the app starts serving it imports the clips in ``TDBM_CLIPS_DIR`` (idempotent, so several
workers may do it) and recounts the clips' assignment loads (app.services.loads).

Around every request (outermost first): :class:`app.web.headers.SecurityHeaders`, then
:class:`app.web.limits.RequestLimits` (cross-site refusal, body cap and deadline, admission).
Errors: every 4xx is ``{"detail": ...}``; a lost or overloaded database is a 503 with
``Retry-After`` (an HTML page for the participant pages), never a 500. The errors the code raises
on purpose are the tree of :mod:`analysis.errors`; :data:`ERROR_STATUS` is the one table of
their statuses (a 422's ``detail`` is the usual list of items, naming the field). Anything else
a request raises, a bare ``ValueError`` from a bug included, is logged with its traceback and
answered with a 500 and the generic :data:`INTERNAL_ERROR_DETAIL`, never a 4xx.
"""

from __future__ import annotations

import logging
import re
import secrets
import sys
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException

from analysis.errors import (
    AuthenticationError,
    ConfigurationError,
    ConflictError,
    HeavyBusyError,
    InputError,
    NotFoundError,
    NotPermittedError,
    TdbmError,
    UnavailableError,
    WorkLimitError,
)
from app.api import admin, fits, planner
from app.api import survey as survey_api
from app.api.errors import error_item, validation_detail
from app.db import REPO_DIR, check_migrated, make_engine, make_sessionmaker
from app.heavy import HeavyPool
from app.security import ClientLimit
from app.services.clips import import_manifest
from app.services.loads import recount_loads
from app.settings import MIN_ADMIN_TOKEN_LENGTH, Settings, get_settings
from app.web.headers import SecurityHeaders
from app.web.limits import RequestLimits

__all__ = [
    "API_PREFIX",
    "ERROR_STATUS",
    "INTERNAL_ERROR_DETAIL",
    "ConfigurationError",
    "STATIC_DIR",
    "create_app",
    "status_of",
]

log = logging.getLogger("tdbm.app")

API_PREFIX = "/api/v1"
STATIC_DIR = REPO_DIR / "static"

#: What FastAPI answers (400) when reading a JSON body fails for a reason other than syntax.
FASTAPI_BODY_ERROR = "There was an error parsing the body"

#: The HTTP status of each class of the error tree (analysis.errors), most specific first; an
#: error answers the status of the first class of its MRO found here (:func:`status_of`). A
#: TdbmError of no class here (DependencyError, SetupError: the server's fault) is a 500.
ERROR_STATUS: dict[type[TdbmError], int] = {
    WorkLimitError: 413,
    InputError: 422,
    AuthenticationError: 401,
    NotPermittedError: 403,
    NotFoundError: 404,
    ConflictError: 409,
    UnavailableError: 503,
}

#: The whole body of a 500: what went wrong is in the server's log, not in the answer.
INTERNAL_ERROR_DETAIL = "internal server error; the error is logged on the server"


def status_of(exc: BaseException) -> int:
    """The status :data:`ERROR_STATUS` gives ``exc`` (500 when no class of its MRO is there)."""
    for cls in type(exc).__mro__:
        if issubclass(cls, TdbmError) and cls in ERROR_STATUS:
            return ERROR_STATUS[cls]
    return 500


#: The relaxed policy of the /docs page only (app.web.headers): Swagger UI from its CDN.
DOCS_CDN = "https://cdn.jsdelivr.net"


def _admin_token(settings: Settings) -> str:
    make_one = "`python -c 'import secrets; print(secrets.token_urlsafe(32))'`"
    if settings.admin_token is not None:
        token = settings.admin_token.get_secret_value()
        if len(token) < MIN_ADMIN_TOKEN_LENGTH:
            raise ConfigurationError(
                f"TDBM_ADMIN_TOKEN is {len(token)} characters long; it must have at least "
                f"{MIN_ADMIN_TOKEN_LENGTH} so that it cannot be guessed. Make one with {make_one}."
            )
        return token
    if not settings.demo:
        raise ConfigurationError(
            "TDBM_ADMIN_TOKEN is not set: the researcher routes and dashboard need it. Set it "
            f"to a long random string (e.g. {make_one}), or set TDBM_DEMO=1 to have one "
            "generated."
        )
    token = secrets.token_urlsafe(32)
    print(f"TDBM demo mode: admin token for this run is {token}", file=sys.stderr, flush=True)
    return token


def _is_page(request: Request) -> bool:
    return not request.url.path.startswith((API_PREFIX, "/media/", "/openapi.json"))


def _busy(request: Request, detail: str) -> Response:
    """503 + Retry-After: JSON for programs, a short page for participants' browsers."""
    settings: Settings = request.app.state.settings
    headers = {"Retry-After": str(settings.retry_after_s)}
    if _is_page(request):
        from app.web.render import templates

        return templates.TemplateResponse(
            request,
            "busy.html",
            {
                "study_title": settings.study_title,
                "retry_s": settings.retry_after_s,
                "reload": request.method == "GET",
            },
            status_code=503,
            headers=headers,
        )
    return JSONResponse({"detail": detail}, status_code=503, headers=headers)


def _internal_error(request: Request, exc: BaseException) -> Response:
    # Starlette's server-error middleware calls this, answers, then re-raises the error to the
    # server, which logs it again without the request; this line names the request.
    log.error(
        "unexpected %s on %s %s",
        type(exc).__name__,
        request.method,
        request.url.path,
        exc_info=(type(exc), exc, exc.__traceback__),
    )
    return JSONResponse({"detail": INTERNAL_ERROR_DETAIL}, status_code=500)


_HTTP_METHODS = frozenset({"get", "put", "post", "delete", "options", "head", "patch", "trace"})


def _allowed_methods(request: Request) -> str | None:
    """The ``Allow`` header of a 405 on an API path: every method the schema documents for the
    path (None for a path the schema does not describe)."""
    path = request.url.path
    for template, operations in request.app.openapi()["paths"].items():
        pieces = re.split(r"\{[^}/]+\}", template)
        if re.fullmatch("[^/]+".join(map(re.escape, pieces)), path):
            methods = {m.upper() for m in operations if m in _HTTP_METHODS}
            return ", ".join(sorted(methods | ({"HEAD"} if "GET" in methods else set())))
    return None


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(TdbmError)
    async def _domain_error(request: Request, exc: TdbmError) -> Response:
        code = status_of(exc)
        if code == 500:
            return _internal_error(request, exc)
        if isinstance(exc, HeavyBusyError):
            return _busy(request, f"the server is busy: {exc}")
        detail: Any = exc.detail
        if code == 422:
            loc = [exc.location, *exc.field.split(".")] if exc.field else [exc.location]
            detail = [error_item(exc.field, exc.detail, exc.error_type, loc)]
        return JSONResponse({"detail": detail}, status_code=code)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> Response:
        return _internal_error(request, exc)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": validation_detail(exc.errors())}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 400 and exc.detail == FASTAPI_BODY_ERROR:
            # FastAPI's answer to a body its JSON parser gave up on for a reason other than
            # syntax: nested deeper than the parser's recursion limit, or not UTF-8.
            msg = (
                "the body is not JSON this API can read (nested too deeply, not UTF-8, or an "
                "integer of more than 4,300 digits)"
            )
            detail = [error_item("", msg, "json_invalid")]
            return JSONResponse({"detail": detail}, status_code=422)
        if exc.status_code == 405:
            # Starlette names the methods of the first route with this path only; a path
            # served by several routes (GET and POST /fits) must list them all.
            allow = _allowed_methods(request)
            headers = dict(exc.headers or {}) | ({"Allow": allow} if allow else {})
            return JSONResponse({"detail": exc.detail}, status_code=405, headers=headers)
        return await http_exception_handler(request, exc)

    async def _database_unavailable(request: Request, exc: Exception) -> Response:
        # A lost connection, a restarting server, a pool or lock wait that ran out: the
        # request may be retried (every survey write is idempotent or safe to repeat).
        log.warning("database unavailable for %s %s: %s", request.method, request.url.path, exc)
        return _busy(request, "the database is busy or restarting; please retry")

    app.add_exception_handler(OperationalError, _database_unavailable)
    app.add_exception_handler(PoolTimeoutError, _database_unavailable)

    @app.exception_handler(DBAPIError)
    async def _dbapi_error(request: Request, exc: DBAPIError) -> Response:
        if exc.connection_invalidated:
            return await _database_unavailable(request, exc)
        raise exc


#: Statuses any operation may answer before it runs (app.web.limits, the error handlers).
MIDDLEWARE_RESPONSES = {
    "422": {
        "description": "a field is invalid; in the path or the query string, a control "
        "character (the detail names the field)"
    },
    "503": {"description": "the server or its database is busy (Retry-After): retry"},
}
#: ... and any operation with a body, or that changes state.
MIDDLEWARE_WRITE_RESPONSES = {
    "403": {"description": "refused: a cross-site request (Origin of another site)"},
    "408": {"description": "the body did not arrive in time"},
    "413": {"description": "the body is over the limit (the detail names it)"},
}


def _complete_openapi(app: FastAPI) -> None:
    """What FastAPI cannot know about the schema, added once when it is first built: the
    planner's request models (its route reads the raw body, app.api.planner) and the statuses
    the middleware answers for every operation (a 422 too: any path or query string may hold a
    control character, app.web.limits)."""
    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = default_openapi()
        schema.setdefault("components", {}).setdefault("schemas", {}).update(
            planner.PLANNER_COMPONENTS
        )
        for operations in schema["paths"].values():
            for method, operation in operations.items():
                responses = operation.setdefault("responses", {})
                extra = dict(MIDDLEWARE_RESPONSES)
                if method in ("post", "put", "patch", "delete"):
                    extra |= MIDDLEWARE_WRITE_RESPONSES
                for code, response in extra.items():
                    responses.setdefault(code, response)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app(settings: Settings | None = None, *, prewarm: bool = False) -> FastAPI:
    """Build the app for ``settings`` (default: :func:`app.settings.get_settings`).

    ``prewarm`` starts the heavy-work processes with the app (``tdbm serve``) instead of on
    the first heavy request (tests, scripts).
    """
    settings = settings or get_settings()
    admin_token = _admin_token(settings)
    engine = _migrated_engine(settings)
    heavy = HeavyPool(
        settings.database_url,
        workers=settings.heavy_workers,
        queue=settings.heavy_queue,
        wait_s=settings.queue_timeout_s,
        run_s=settings.heavy_timeout_s,
    )
    app = FastAPI(
        title="TDBM survey and analysis",
        version="0.1.0",
        description="Survey of driver behaviour ratings, mapping fits and planner (DESIGN §10).",
        lifespan=_lifespan(settings, engine, heavy, prewarm=prewarm),
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.admin_token = admin_token
    app.state.engine = engine
    app.state.sessionmaker = make_sessionmaker(engine)
    app.state.heavy = heavy
    app.state.auth_failures = ClientLimit(settings.auth_failures_limit)
    app.state.participant_failures = ClientLimit(settings.participant_failures_limit)
    app.state.creations = ClientLimit(settings.create_limit)
    _install_error_handlers(app)
    _add_health_and_docs(app)
    _complete_openapi(app)
    _include_routers(app)
    # Added last = outermost: headers go on every response, the limits' refusals included.
    app.add_middleware(RequestLimits, settings=settings, heavy=heavy)
    app.add_middleware(SecurityHeaders)
    return app


def _migrated_engine(settings: Settings) -> Engine:
    """The database engine, once the schema is checked to be at the latest revision."""
    engine = make_engine(settings.database_url, pool_size=settings.max_concurrent_requests)
    try:
        check_migrated(engine)
    finally:
        # Close the checking connection now: an app built but never served (a script, a
        # test) then holds no open connection; requests reopen the pool lazily.
        engine.dispose()
    return engine


def _lifespan(
    settings: Settings, engine: Engine, heavy: HeavyPool, *, prewarm: bool
) -> Callable[[FastAPI], AbstractAsyncContextManager[None]]:
    """What the app does when it starts serving (import ``TDBM_CLIPS_DIR``, recount the loads,
    start the heavy workers when asked) and when it stops (close the pool)."""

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
        with app.state.sessionmaker() as session:
            recount_loads(session, settings)
        if prewarm:
            heavy.prewarm()
        try:
            yield
        finally:
            engine.dispose()

    return lifespan


def _add_health_and_docs(app: FastAPI) -> None:
    """``/healthz`` and the Swagger page ``/docs`` (neither in the schema)."""

    @app.get("/healthz", include_in_schema=False)
    async def healthz() -> dict[str, str]:
        """Liveness: the process answers (no database; the proxy's health check)."""
        return {"status": "ok"}

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        nonce = secrets.token_urlsafe(16)
        page = get_swagger_ui_html(openapi_url="/openapi.json", title=f"{app.title} – API")
        html = bytes(page.body).decode().replace("<script>", f'<script nonce="{nonce}">')
        policy = (
            f"default-src 'self'; script-src {DOCS_CDN} 'nonce-{nonce}'; "
            f"style-src {DOCS_CDN} 'unsafe-inline'; img-src 'self' data: "
            "https://fastapi.tiangolo.com; connect-src 'self'; object-src 'none'; "
            "base-uri 'none'; frame-ancestors 'none'"
        )
        return HTMLResponse(html, headers={"Content-Security-Policy": policy})


def _include_routers(app: FastAPI) -> None:
    """The API under :data:`API_PREFIX`, then the pages, media and static files."""
    app.include_router(survey_api.router, prefix=API_PREFIX)
    app.include_router(admin.router, prefix=API_PREFIX)
    app.include_router(fits.router, prefix=API_PREFIX)
    app.include_router(planner.router, prefix=API_PREFIX)

    from app.web import dashboard, media, pages

    app.include_router(media.router)
    app.include_router(pages.router)
    app.include_router(dashboard.router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")


def create_served_app() -> FastAPI:
    """The factory ``tdbm serve --workers N`` hands uvicorn: the environment's settings, heavy
    workers started at once, and exit when the master process disappears (app.server)."""
    from app.server import watch_master

    watch_master()
    return create_app(prewarm=True)
