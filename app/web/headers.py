"""Security headers on every response (:class:`SecurityHeaders`, an ASGI middleware).

- ``Content-Security-Policy``: scripts, styles, images, media and fetches only from this origin;
  no inline script or style, no ``on…=`` attributes, no plugins, no ``<base>``, forms post
  only here, and no framing (``frame-ancestors 'none'``). Every template keeps its script and
  style in ``static/``. The one exception is FastAPI's ``/docs`` page, whose Swagger UI comes
  from a CDN with one inline start-up script: it gets its own policy (app.main) allowing that
  CDN and that script's nonce, and nothing else.
- ``X-Content-Type-Options: nosniff``, ``X-Frame-Options: DENY`` (for browsers that predate
  ``frame-ancestors``), ``Referrer-Policy: same-origin`` (a participant's ``PROLIFIC_PID`` in
  the URL never leaks to another site), ``Cross-Origin-Opener-Policy: same-origin``, and a
  ``Permissions-Policy`` that turns off camera, microphone and location.
- ``Strict-Transport-Security`` (one year) when the request came over https (directly, or
  through a proxy that uvicorn's ``--proxy-headers`` trusts).
- ``Cache-Control: no-store`` on the API, the survey and the dashboard unless a route set its
  own: these carry personal data (platform ids, ratings) that no shared cache should keep.
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["CONTENT_SECURITY_POLICY", "SecurityHeaders"]

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "media-src 'self'; connect-src 'self'; font-src 'self'; object-src 'none'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)

HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "same-origin",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Permissions-Policy": "camera=(), microphone=(), geolocation=()",
}
HSTS = "max-age=31536000"
NO_STORE_PREFIXES = ("/api/", "/survey/", "/dashboard")


class SecurityHeaders:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.setdefault("Content-Security-Policy", CONTENT_SECURITY_POLICY)
                for name, value in HEADERS.items():
                    headers.setdefault(name, value)
                if scope.get("scheme") == "https":
                    headers.setdefault("Strict-Transport-Security", HSTS)
                if scope["path"].startswith(NO_STORE_PREFIXES) or scope["path"] == "/":
                    headers.setdefault("Cache-Control", "no-store")
            await send(message)

        await self.app(scope, receive, send_with_headers)
