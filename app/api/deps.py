"""FastAPI dependencies shared by every router: settings, a database session, who is calling.

``SessionDep``      a SQLAlchemy :class:`~sqlalchemy.orm.Session` per request, closed afterwards;
                    services commit their own single transaction. Rule: a route or dependency
                    that reads must not leave its transaction open across a thread-pool hop
                    (commit/rollback before returning from a dependency; never touch the
                    session from an ``async def`` route)
``SettingsDep``     the :class:`~app.settings.Settings` the app was created with
``AdminDep``        401 unless the researcher's ``Authorization: Bearer <TDBM_ADMIN_TOKEN>``
                    header or a live dashboard session cookie is present; 429 for an address
                    over the admin-failure limit
``participant_token``  the bearer token of a participant route (401 without one, 429 over the
                    failure limit of the id it names); the routes check it in their own
                    database call

The three limits (admin failures, participant-token failures, creations) are kept apart and
keyed as app.security describes.

:func:`in_session` is how the hot ``async def`` routes reach the database: the whole database
part of a request runs in one thread-pool call with its own session, closed (connection back
in the pool) before the call returns, so no connection is ever held while a response is
validated or sent.
"""

from __future__ import annotations

import hmac
import logging
from collections.abc import AsyncIterator, Callable
from typing import Annotated, Any, TypeVar

from fastapi import Depends, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from app.models import AdminSession
from app.security import ClientLimit, check_csrf, find_admin_session
from app.settings import Settings
from app.text import check_fields

__all__ = [
    "ADMIN_COOKIE",
    "AdminDep",
    "AdminWriteDep",
    "SessionDep",
    "SettingsDep",
    "admin_session",
    "bearer_token",
    "check_auth_allowed",
    "check_creation_allowed",
    "client_key",
    "form_data",
    "get_session",
    "in_session",
    "participant_token",
    "is_admin_token",
    "unknown_participant",
    "record_auth_failure",
    "require_admin",
]

log = logging.getLogger("tdbm.app")

ADMIN_COOKIE = "tdbm_admin"

T = TypeVar("T")


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    # An *async* generator on purpose: creating and closing a Session does no waiting I/O
    # (close only rolls back what is left), and running the teardown on the event loop means
    # it never queues behind a full thread pool.
    session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        try:
            session.close()
        except DBAPIError as exc:
            # The connection died under us (the server restarted, the backend was terminated):
            # the request has been answered already; the pool drops the broken connection.
            log.warning("closing a database session failed: %s", exc)


async def in_session(request: Request, work: Callable[..., T], /, *args: Any, **kwargs: Any) -> T:
    """``work(session, *args, **kwargs)`` in the thread pool with a fresh session, closed after.

    A connection lost before the work finished is retried once with a new connection when the
    work is idempotent (the survey's reads and response submissions are); callers of work that
    is not pass ``_retry=False``.
    """
    retry = kwargs.pop("_retry", True)
    sessionmaker = request.app.state.sessionmaker

    def run() -> T:
        for attempt in (1, 2):
            session = sessionmaker()
            try:
                return work(session, *args, **kwargs)
            except DBAPIError as exc:
                if not (retry and exc.connection_invalidated and attempt == 1):
                    raise
                log.warning("database connection lost; retrying once: %s", exc.orig)
            finally:
                try:
                    session.close()
                except DBAPIError as exc:
                    log.warning("closing a database session failed: %s", exc)
        raise AssertionError("unreachable")

    return await run_in_threadpool(run)


async def form_data(request: Request) -> dict[str, str]:
    """The submitted form as a dict (read on the event loop, so the route itself can be sync);
    a field holding a control character is a 422 naming it (app.text)."""
    form = await request.form()
    fields = {k: v for k, v in form.items() if isinstance(v, str)}
    check_fields("form", fields.items())
    return fields


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]


def bearer_token(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        return None
    return value.strip()


def client_key(request: Request) -> str:
    """Who is calling, for the failure limit: the client address (behind a proxy, uvicorn's
    ``--proxy-headers`` has already replaced it with the forwarded one)."""
    return request.client.host if request.client else "unknown"


def _too_many(limit: ClientLimit, key: str, what: str) -> HTTPException:
    wait = limit.retry_after_s(key)
    return HTTPException(
        status.HTTP_429_TOO_MANY_REQUESTS,
        detail=f"too many {what} from this client; retry in {wait} s",
        headers={"Retry-After": str(wait)},
    )


def check_auth_allowed(request: Request) -> None:
    """429 with Retry-After when this address has used up its admin failures (researcher
    routes and the dashboard login)."""
    failures, client = request.app.state.auth_failures, client_key(request)
    if failures.blocked(client):
        raise _too_many(failures, client, "failed authentications")


def record_auth_failure(request: Request) -> None:
    request.app.state.auth_failures.record(client_key(request))


def _participant_key(request: Request, token: str | None) -> str:
    # The address and the participant id the token names (app.security): failures against one
    # id never block another participant behind the same address.
    claimed = (token or "").partition(".")[0][:32]
    return f"{client_key(request)} {claimed}"


def check_creation_allowed(request: Request) -> None:
    """Count one participant creation for this address; 429 with Retry-After over the limit."""
    creations, client = request.app.state.creations, client_key(request)
    if not creations.record(client):
        raise _too_many(creations, client, "new participants")


def _unauthorized(request: Request, detail: str) -> HTTPException:
    record_auth_failure(request)
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED, detail=detail, headers={"WWW-Authenticate": "Bearer"}
    )


def is_admin_token(request: Request, presented: str) -> bool:
    admin_token: str = request.app.state.admin_token
    return hmac.compare_digest(presented.encode(), admin_token.encode())


def admin_session(request: Request, session: Session) -> AdminSession | None:
    """The live researcher session of this request's cookie, or None."""
    return find_admin_session(session, request.cookies.get(ADMIN_COOKIE))


def require_admin(request: Request, session: SessionDep) -> None:
    check_auth_allowed(request)
    presented = bearer_token(request)
    if presented is not None:
        if is_admin_token(request, presented):
            return
        raise _unauthorized(request, "wrong admin token")
    if admin_session(request, session) is None:
        raise _unauthorized(
            request, "researcher routes need 'Authorization: Bearer <TDBM_ADMIN_TOKEN>'"
        )


AdminDep = Annotated[None, Depends(require_admin)]


def require_admin_write(request: Request, session: SessionDep) -> None:
    """:func:`require_admin`, and with the session cookie (not the Bearer header) the session's
    CSRF token in ``X-CSRF-Token`` (403 otherwise)."""
    require_admin(request, session)
    if bearer_token(request) is not None:
        return
    login = admin_session(request, session)
    if login is None or not check_csrf(login.csrf_token, request.headers.get("x-csrf-token")):
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            detail="a state change with the dashboard cookie needs the page's CSRF token "
            "in X-CSRF-Token",
        )


AdminWriteDep = Annotated[None, Depends(require_admin_write)]


def participant_token(request: Request) -> str:
    """The bearer token of a participant route: 429 when this address has used up the failures
    of the participant id it names, 401 without a token or with the admin token (which is
    counted nowhere: it is a credential, for other routes)."""
    token = bearer_token(request)
    failures, key = request.app.state.participant_failures, _participant_key(request, token)
    if failures.blocked(key):
        raise _too_many(failures, key, "failed participant authentications")
    if token is not None and is_admin_token(request, token):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="this is the admin token; participant routes need a participant's token",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if token is None:
        raise unknown_participant(
            request,
            None,
            "participant routes need 'Authorization: Bearer <token>' "
            "(the token POST /api/v1/participants returned)",
        )
    return token


def unknown_participant(
    request: Request, token: str | None, detail: str = "unknown or revoked participant token"
) -> HTTPException:
    """A 401 for a participant route, counted against the id ``token`` names."""
    request.app.state.participant_failures.record(_participant_key(request, token))
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED, detail=detail, headers={"WWW-Authenticate": "Bearer"}
    )
