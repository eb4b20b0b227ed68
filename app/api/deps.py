"""FastAPI dependencies shared by every router: settings, a database session, who is calling.

``SessionDep``      a SQLAlchemy :class:`~sqlalchemy.orm.Session` per request, closed afterwards;
                    services commit their own single transaction. Rule: a route or dependency
                    that reads must not leave its transaction open across a thread-pool hop
                    (commit/rollback before returning from a dependency; never touch the
                    session from an ``async def`` route)
``SettingsDep``     the :class:`~app.settings.Settings` the app was created with
``AdminDep``        401 unless the researcher's ``Authorization: Bearer <TDBM_ADMIN_TOKEN>``
                    header or dashboard cookie is present
``ParticipantDep``  the :class:`~app.models.Participant` whose bearer token is presented (401)
"""

from __future__ import annotations

import hmac
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from sqlalchemy.orm import Session

from app.models import Participant
from app.security import admin_cookie_value, hash_token
from app.settings import Settings

__all__ = [
    "ADMIN_COOKIE",
    "AdminDep",
    "ParticipantDep",
    "SessionDep",
    "SettingsDep",
    "admin_cookie_value",
    "bearer_token",
    "form_data",
    "get_session",
    "hash_token",
    "is_admin",
    "require_admin",
]

ADMIN_COOKIE = "tdbm_admin"


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    # An *async* generator on purpose: creating and closing a Session does no waiting I/O
    # (close only rolls back what is left), and running the teardown on the event loop means
    # it never queues behind a full thread pool. A sync generator's teardown does queue, and
    # on SQLite, where every transaction holds the write lock (app.db), a read transaction
    # left open until teardown could then stall every other request.
    session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        session.close()


async def form_data(request: Request) -> dict[str, str]:
    """The submitted form as a dict (read on the event loop, so the route itself can be sync)."""
    form = await request.form()
    return {k: v for k, v in form.items() if isinstance(v, str)}


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]


def bearer_token(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        return None
    return value.strip()


def is_admin(request: Request) -> bool:
    admin_token: str = request.app.state.admin_token
    presented = bearer_token(request)
    if presented is not None and hmac.compare_digest(presented, admin_token):
        return True
    cookie = request.cookies.get(ADMIN_COOKIE)
    return cookie is not None and hmac.compare_digest(cookie, admin_cookie_value(admin_token))


def require_admin(request: Request) -> None:
    if not is_admin(request):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="researcher routes need 'Authorization: Bearer <TDBM_ADMIN_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )


AdminDep = Annotated[None, Depends(require_admin)]


def require_participant(request: Request, session: SessionDep) -> Participant:
    token = bearer_token(request)
    if token is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="participant routes need 'Authorization: Bearer <token>' "
            "(the token POST /api/v1/participants returned)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    participant_id, _, _ = token.partition(".")
    participant = session.get(Participant, participant_id)
    if participant is None or not hmac.compare_digest(participant.token_hash, hash_token(token)):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="unknown or revoked participant token",
            headers={"WWW-Authenticate": "Bearer"},
        )
    # End the read transaction here: the route runs in another thread-pool hop, and a
    # transaction must never stay open across one (see get_session).
    session.commit()
    return participant


ParticipantDep = Annotated[Participant, Depends(require_participant)]
