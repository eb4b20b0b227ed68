"""Secrets and who may do what: token hashing, researcher sessions, CSRF tokens, and the
per-client limit on authentication failures.

Researcher sessions (the dashboard login) live in the ``admin_sessions`` table: the cookie
holds a random id, the table its sha256, an expiry, a CSRF token and, after logout, the time it
was revoked. So logging out revokes the cookie for every worker process, and an old cookie
opens nothing.

CSRF: every state-changing request a browser may send with the researcher cookie (refit,
logout) must carry the session's CSRF token (form field ``csrf_token`` or header
``X-CSRF-Token``); the login form, before any session exists, carries a token that must equal
the one in its short-lived ``tdbm_login_csrf`` cookie (the double-submit pattern). On top,
:mod:`app.web.limits` refuses every state-changing request whose ``Origin`` (or ``Referer``)
is another site.

Limits per client, each a :class:`ClientLimit` (the ``limits`` library's moving window in
process memory, so each worker process counts its own; see docs/survey.md), kept apart so that
one bad client behind a shared address (a campus NAT, a proxy) cannot lock out the honest
participants behind the same address:

- **admin failures** (a wrong admin token as Bearer or in the login form, no credentials on a
  researcher route), keyed by the client address: over the limit that address gets 429 with
  ``Retry-After`` on every researcher route until the window has passed, right token or not,
  since otherwise guessing the one admin token could simply go on;
- **participant-token failures** (an unknown or revoked participant token, a participant route
  without one), keyed by the address *and* the participant id the token names: over the limit
  only that id is refused from that address. A participant token carries 192 random bits, so
  there is nothing to gain by guessing across ids, and an honest participant's own id is never
  the one a stranger's failures count against. The admin token sent to a participant route is
  a 401 that counts nowhere (a researcher's script calling the wrong route locks out no one);
- **creations** (``POST /api/v1/participants``, resumes and refusals included since the count
  comes before the database is asked, and a consent that would create a participant), keyed
  by the address: over the limit the address gets 429 until the window has passed.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import time
from datetime import timedelta

from limits import parse
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import begin_write
from app.models import AdminSession, utcnow

__all__ = [
    "ADMIN_SESSION_HOURS",
    "ClientLimit",
    "check_csrf",
    "end_admin_session",
    "find_admin_session",
    "hash_token",
    "new_csrf_token",
    "start_admin_session",
]

#: Lifetime of a dashboard login [h].
ADMIN_SESSION_HOURS = 12


def hash_token(token: str) -> str:
    """sha256 hex of a token (participant tokens and session ids: only the hash is stored)."""
    return hashlib.sha256(token.encode()).hexdigest()


def new_csrf_token() -> str:
    return secrets.token_urlsafe(32)


def check_csrf(expected: str | None, presented: str | None) -> bool:
    """Whether ``presented`` is the CSRF token ``expected`` (constant time; both must exist)."""
    if not expected or not presented:
        return False
    return hmac.compare_digest(expected.encode(), presented.encode())


def start_admin_session(session: Session) -> tuple[str, AdminSession]:
    """Store a new researcher session; returns the cookie value (shown once) and the row."""
    cookie = secrets.token_urlsafe(32)
    now = utcnow()
    row = AdminSession(
        id_hash=hash_token(cookie),
        csrf_token=new_csrf_token(),
        created_at=now,
        expires_at=now + timedelta(hours=ADMIN_SESSION_HOURS),
    )
    begin_write(session)
    session.add(row)
    session.commit()
    return cookie, row


def find_admin_session(session: Session, cookie: str | None) -> AdminSession | None:
    """The live (not expired, not revoked) session this cookie names, or None."""
    if not cookie or len(cookie) > 200:
        return None
    row = session.get(AdminSession, hash_token(cookie))
    session.commit()
    if row is None or row.revoked_at is not None or row.expires_at <= utcnow():
        return None
    return row


def end_admin_session(session: Session, cookie: str | None) -> None:
    """Revoke the session this cookie names (logout); unknown cookies are ignored."""
    if not cookie or len(cookie) > 200:
        return
    begin_write(session)
    session.execute(
        update(AdminSession)
        .where(AdminSession.id_hash == hash_token(cookie), AdminSession.revoked_at.is_(None))
        .values(revoked_at=utcnow())
    )
    # Expired sessions are no use to anyone: drop them here, where a write is happening anyway.
    expired = select(AdminSession.id_hash).where(AdminSession.expires_at <= utcnow())
    for id_hash in session.scalars(expired).all():
        session.delete(session.get(AdminSession, id_hash))
    session.commit()


class ClientLimit:
    """Events (failures, creations) per client key in a moving window (``limits``).

    Parameters
    ----------
    rule : str
        The ``limits`` notation, e.g. ``"10/minute"``: that many events per key per window;
        the key is then refused until the oldest event ages out.
    """

    def __init__(self, rule: str) -> None:
        self.limit = parse(rule)
        self._window = MovingWindowRateLimiter(MemoryStorage())

    def blocked(self, client: str) -> bool:
        return not self._window.test(self.limit, client)

    def record(self, client: str) -> bool:
        """Count one event; False when the key was already at the limit (not counted)."""
        return self._window.hit(self.limit, client)

    def retry_after_s(self, client: str) -> int:
        """Seconds until ``client`` may try again (≥ 1)."""
        reset = self._window.get_window_stats(self.limit, client).reset_time
        return max(1, math.ceil(reset - time.time()))
