"""What every request passes before the app sees it (one ASGI middleware, :class:`RequestLimits`):

1. **Cross-site refusal**: a state-changing request (POST, PUT, PATCH, DELETE) whose ``Origin``
   (or, without one, ``Referer``) names another site gets 403, before anything is read. Programs
   that send neither are unaffected; they authenticate with a Bearer token, which a browser
   never attaches by itself.
2. **Body cap**: a ``Content-Length`` over the route's limit gets 413 naming the limit without
   the body being read; a body sent without one is counted as it arrives and cut off at the
   limit. The limit is ``max_body_bytes`` (64 kB: a response is about 0.3 kB) everywhere except
   the planner (``planner_max_body_bytes``). JSON nesting is bounded by the parser (a body
   nested deeper than Python's recursion limit is a 422, app.main).
3. **Body timeout**: the whole body must arrive within ``body_timeout_s`` (408 otherwise), so a
   client trickling bytes cannot keep a request open. (Header timeouts are the server's job:
   app.server.)
4. **Admission**: at most ``max_concurrent_requests`` requests are inside the app at once; the
   rest wait, first come first served, up to ``queue_timeout_s``, then get 503 with
   ``Retry-After`` (so do arrivals beyond ``max_queued_requests`` waiting). A request's slot is
   freed when its response starts, so slow downloads (videos) do not hold one. The body is read
   before the slot is taken, so slow uploads do not hold one either. Heavy requests (refits,
   large planner bodies) bypass this queue and are bounded by :class:`app.heavy.HeavyPool`
   instead; ``/healthz`` and ``/static`` bypass it too (no database).

5. **Text**: a path or a query parameter (name or value) holding NUL or another control
   character is a 422 naming it (app.text), before any route sees it.

**Refusals are read by the client.** A server that answers and closes while the request body
is still arriving makes the client's kernel see a TCP reset, and most clients then report a
broken connection, not the answer. So before a refusal the middleware reads and discards the
rest of the body, up to :data:`DRAIN_MAX_BYTES` (or the route's limit when larger) within
``body_timeout_s``, then answers with ``connection: close``. A body declared larger than that
is answered without being read (the client may see the reset); a client that sends
``Expect: 100-continue`` gets the answer before it sends any of its body.

Why not Starlette's ``RequestBodyLimitMiddleware`` (or uvicorn's ``limit_concurrency``): the
first answers a plain-text 413 that does not name the limit and has no read deadline; the second
refuses with 503 at once rather than letting a burst wait a moment, which is what keeps a
participant arriving with 200 others from seeing an error at all.
"""

from __future__ import annotations

import json
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import anyio
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from analysis.errors import ControlCharacterError
from app.api.errors import error_item
from app.heavy import PLANNER_INLINE_BYTES, HeavyPool
from app.settings import Settings
from app.text import check_fields

__all__ = ["PLANNER_PATH", "REFIT_PATH", "RequestLimits", "is_heavy", "origin_of"]

PLANNER_PATH = "/api/v1/planner/evaluate"
REFIT_PATH = "/api/v1/fits"

#: The most a refusal reads (and discards) of a body still arriving, so that the client sees
#: the answer instead of a reset; the route's own limit when that is larger [bytes].
DRAIN_MAX_BYTES = 1_000_000

UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
EXEMPT_PREFIXES = ("/static/",)
EXEMPT_PATHS = frozenset({"/healthz"})


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope["headers"]:
        if key == name:
            return value.decode("latin-1")
    return None


def _content_length(scope: Scope) -> int | None:
    value = _header(scope, b"content-length")
    try:
        return int(value) if value is not None else None
    except ValueError:
        return None


def is_heavy(scope: Scope) -> bool:
    """Whether a request goes to the heavy workers: a refit, or a planner body that is large
    (or of unknown length)."""
    if scope["method"] != "POST":
        return False
    if scope["path"] == REFIT_PATH:
        return True
    if scope["path"] == PLANNER_PATH:
        length = _content_length(scope)
        return length is None or length > PLANNER_INLINE_BYTES
    return False


def origin_of(url: str) -> str | None:
    """``scheme://host[:port]`` of a URL, lower-cased (None when it has none)."""
    parts = urlsplit(url)
    if not parts.scheme or not parts.netloc:
        return None
    return f"{parts.scheme}://{parts.netloc}".lower()


class _Refused(Exception):
    def __init__(self, status: int, detail: Any, headers: dict[str, str] | None = None) -> None:
        self.status, self.detail, self.headers = status, detail, headers or {}
        #: Whether the request's body has been read to its end (nothing left to drain).
        self.body_read = False


def _check_text(scope: Scope) -> None:
    """422 for a control character in the path or a query parameter (app.text)."""
    try:
        check_fields("path", [("path", scope["path"])])
        query = scope.get("query_string", b"").decode("latin-1")
        check_fields("query", parse_qsl(query, keep_blank_values=True))
    except ControlCharacterError as exc:
        item = error_item(exc.field, exc.detail, exc.error_type, [exc.location, exc.field])
        raise _Refused(422, [item]) from None


async def _answer(send: Send, status: int, detail: Any, headers: dict[str, str]) -> None:
    body = json.dumps({"detail": detail}).encode()
    raw = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        # Whatever the refused request still had to send is not wanted: close afterwards.
        (b"connection", b"close"),
        *((k.lower().encode(), v.encode()) for k, v in headers.items()),
    ]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


class RequestLimits:
    """The middleware of the module docstring.

    Parameters
    ----------
    app : ASGI app
    settings : Settings
        ``max_concurrent_requests``, ``max_queued_requests``, ``queue_timeout_s``,
        ``retry_after_s``, ``max_body_bytes``, ``planner_max_body_bytes``, ``body_timeout_s``,
        ``public_origin``.
    heavy : HeavyPool
        Counts heavy requests in and out.
    """

    def __init__(self, app: ASGIApp, *, settings: Settings, heavy: HeavyPool) -> None:
        self.app = app
        self.settings = settings
        self.heavy = heavy
        self.slots = anyio.CapacityLimiter(settings.max_concurrent_requests)

    def _busy(self, what: str) -> _Refused:
        wait = self.settings.retry_after_s
        return _Refused(
            503,
            f"the server is busy ({what}); please retry in {wait} s",
            {"Retry-After": str(wait)},
        )

    def _check_origin(self, scope: Scope) -> None:
        if scope["method"] not in UNSAFE_METHODS:
            return
        origin = _header(scope, b"origin")
        if origin is None:
            referer = _header(scope, b"referer")
            if referer is None:
                return
            origin = origin_of(referer) or "null"
        host = _header(scope, b"host") or ""
        expected = (
            origin_of(self.settings.public_origin)
            if self.settings.public_origin
            else f"{scope.get('scheme', 'http')}://{host}".lower()
        )
        if origin.lower() != expected:
            raise _Refused(
                403,
                f"cross-site request refused: Origin {origin!r} is not this site ({expected})",
            )

    def _limit(self, scope: Scope) -> int:
        if scope["path"] == PLANNER_PATH:
            return self.settings.planner_max_body_bytes
        return self.settings.max_body_bytes

    async def _read_body(self, receive: Receive, limit: int) -> list[Message]:
        messages: list[Message] = []
        size = 0
        try:
            with anyio.fail_after(self.settings.body_timeout_s):
                while True:
                    message = await receive()
                    messages.append(message)
                    if message["type"] != "http.request":
                        return messages  # the client went away; let the app see it
                    size += len(message.get("body", b""))
                    if size > limit:
                        refused = _Refused(
                            413, f"request body is larger than the limit of {limit:,} bytes"
                        )
                        more = message.get("more_body", False)
                        refused.body_read = not more or await self._drain(receive, limit, size)
                        raise refused
                    if not message.get("more_body", False):
                        return messages
        except TimeoutError:
            raise _Refused(
                408,
                f"the request body did not arrive within {self.settings.body_timeout_s:g} s",
            ) from None

    async def _drain(self, receive: Receive, limit: int, size: int = 0) -> bool:
        """Read and discard the rest of a refused body (module docstring); whether it all came
        within the bound and the deadline."""
        bound = max(limit, DRAIN_MAX_BYTES)
        with anyio.move_on_after(self.settings.body_timeout_s):
            while size <= bound:
                message = await receive()
                if message["type"] != "http.request":
                    return False
                size += len(message.get("body", b""))
                if not message.get("more_body", False):
                    return size <= bound
        return False

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, refused: _Refused) -> None:
        """Answer ``refused``, after draining what is left of the body when that is bounded."""
        length = _content_length(scope)
        limit = self._limit(scope)
        drainable = (
            not refused.body_read
            and refused.status != 408
            and _header(scope, b"expect") is None
            and (length is None or length <= max(limit, DRAIN_MAX_BYTES))
        )
        if drainable:
            await self._drain(receive, limit)
        await _answer(send, refused.status, refused.detail, refused.headers)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope["path"]
        heavy = is_heavy(scope)
        counted_heavy = False
        body_read = False
        borrower: object | None = None
        try:
            _check_text(scope)
            self._check_origin(scope)
            limit = self._limit(scope)
            length = _content_length(scope)
            if length is not None and length > limit:
                raise _Refused(
                    413, f"request body is {length:,} bytes; the limit is {limit:,} bytes"
                )
            if heavy:
                if not self.heavy.enter():
                    raise self._busy("every worker for heavy requests is taken")
                counted_heavy = True
            messages = await self._read_body(receive, limit)
            body_read = True
            if not heavy and path not in EXEMPT_PATHS and not path.startswith(EXEMPT_PREFIXES):
                stats = self.slots.statistics()
                if (
                    stats.borrowed_tokens >= stats.total_tokens
                    and stats.tasks_waiting >= self.settings.max_queued_requests
                ):
                    raise self._busy("too many requests are waiting")
                borrower = object()
                with anyio.move_on_after(self.settings.queue_timeout_s):
                    await self.slots.acquire_on_behalf_of(borrower)
                if borrower not in self.slots.statistics().borrowers:
                    borrower = None
                    raise self._busy(
                        f"no slot became free within {self.settings.queue_timeout_s:g} s"
                    )
        except _Refused as refused:
            refused.body_read = refused.body_read or body_read
            if counted_heavy:
                self.heavy.leave()
            await self._refuse(scope, receive, send, refused)
            return

        pending = list(messages)

        async def replay() -> Message:
            if pending:
                return pending.pop(0)
            return await receive()

        def release() -> None:
            nonlocal borrower
            if borrower is not None:
                self.slots.release_on_behalf_of(borrower)
                borrower = None

        async def send_and_release(message: Message) -> None:
            if message["type"] == "http.response.start":
                release()
            await send(message)

        try:
            await self.app(scope, replay, send_and_release)
        finally:
            release()
            if counted_heavy:
                self.heavy.leave()
