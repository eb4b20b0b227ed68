"""Token hashing shared by the participant and researcher checks."""

from __future__ import annotations

import hashlib
import hmac

__all__ = ["admin_cookie_value", "hash_token"]


def hash_token(token: str) -> str:
    """sha256 hex of a participant token (only the hash is stored)."""
    return hashlib.sha256(token.encode()).hexdigest()


def admin_cookie_value(admin_token: str) -> str:
    """What the dashboard cookie holds: an HMAC of the token, so the cookie is not the token."""
    return hmac.new(admin_token.encode(), b"tdbm-dashboard-session", hashlib.sha256).hexdigest()
