"""How ``tdbm serve`` runs the app under uvicorn: timeouts, worker lifecycle, file limits.

- **Header timeout**: uvicorn limits the idle time between requests (``timeout_keep_alive``)
  but not how long a client may take to send a request's headers, so 3,000 clients each
  sending a header line every 5 s were all held open (a slow-headers flood).
  :class:`HeaderTimeoutProtocol` (uvicorn's httptools protocol plus a timer) answers 408 and
  closes a connection whose headers are not complete ``header_timeout_s`` after it opened or
  after its request's first byte. The body deadline is enforced by app.web.limits.
- **Keep-alive**: an idle connection stays open :data:`KEEP_ALIVE_S` (330 s), longer than
  any client or proxy in front of the server keeps one (the values are listed there).
- **Open files**: the soft limit on open files is raised to the hard limit at start-up, so
  the connection count is bounded by the machine, not by a default of 1,024.
- **The port**: the command binds the listening socket itself (:func:`listen_on`) before it
  does any other work, and hands that socket to uvicorn (``Server.run(sockets=[sock])``).
  A port another program holds is then a one-line error before anything starts, and no later
  step (the demo's simulated raters, the study's client) can end up talking to that other
  program: between the check and the serving there is no moment where the port is free.
  (A bind-and-close check would leave one, and uvicorn's own bind failure is a log line
  after the app has started up.)
- **Workers**: ``--workers N`` uses uvicorn's own supervisor (it restarts a worker that dies
  and stops them all on SIGINT/SIGTERM). A master killed with SIGKILL cannot stop anything,
  so every worker also watches its parent (:func:`watch_master`) and shuts down when it is
  gone; the port is then free for the next ``tdbm serve`` within a second.

In a deployment the reverse proxy (``deploy/Caddyfile``) adds TLS, its own header and body
timeouts and the body cap in front of these (docs/survey.md, "Deployment").
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import resource
import socket
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from app.heavy import watch_parent

__all__ = [
    "KEEP_ALIVE_S",
    "listen_on",
    "HeaderTimeoutProtocol",
    "MASTER_PID_ENV",
    "raise_open_file_limit",
    "serve",
    "uvicorn_options",
    "watch_master",
]

log = logging.getLogger("tdbm.app")

#: Seconds the server keeps an idle connection open between requests. Longer than every client
#: and proxy in front keeps one idle, so the server never closes a connection just as a client
#: reuses it (the request would be lost without an answer): httpx 5 s, Firefox 115 s
#: (``network.http.keep-alive.timeout``), Chromium 300 s (its longest idle-socket time),
#: Caddy's upstream pool 60 s (``keepalive`` in deploy/Caddyfile).
KEEP_ALIVE_S = 330

#: Set by ``tdbm serve --workers N`` for its workers: the master's pid.
MASTER_PID_ENV = "TDBM_SERVE_MASTER_PID"

REQUEST_TIMEOUT_RESPONSE = (
    b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\n"
    b"content-length: 26\r\nconnection: close\r\n\r\nrequest headers too slow.\n"
)


class HeaderTimeoutProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol, closing connections that send their headers too slowly."""

    #: Seconds a client has for a request's headers (from the settings when None).
    header_timeout_s: float | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None
        if self.header_timeout_s is None:
            from app.settings import get_settings

            type(self).header_timeout_s = get_settings().header_timeout_s

    def _arm_header_timer(self) -> None:
        self._cancel_header_timer()
        assert self.header_timeout_s is not None
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._headers_too_slow)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _headers_too_slow(self) -> None:
        self._header_timer = None
        if not self.transport.is_closing():
            self.transport.write(REQUEST_TIMEOUT_RESPONSE)
            self.transport.close()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_header_timer()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm_header_timer()

    def on_headers_complete(self) -> None:
        self._cancel_header_timer()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)


def raise_open_file_limit() -> int:
    """Raise the soft limit on open files to the hard limit; returns the limit in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or soft < hard:
        target = hard if hard != resource.RLIM_INFINITY else max(soft, 65_536)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError) as exc:  # a container may refuse; keep what we have
            log.warning("could not raise the open-file limit from %d: %s", soft, exc)
    return soft


def watch_master() -> None:
    """In a ``--workers`` worker: shut down when the master that started it is gone (also when
    it went while this worker was still starting: then at once)."""
    master = os.environ.get(MASTER_PID_ENV)
    if master and int(master) != os.getpid():
        watch_parent(int(master))


def uvicorn_options(header_timeout_s: float) -> dict[str, Any]:
    """The options ``tdbm serve`` gives uvicorn (besides host, port and workers)."""
    HeaderTimeoutProtocol.header_timeout_s = header_timeout_s
    return {
        "http": HeaderTimeoutProtocol,
        "proxy_headers": True,
        "timeout_keep_alive": KEEP_ALIVE_S,
        "timeout_graceful_shutdown": 10,
        # A worker that is still importing on a loaded machine is not hung: uvicorn's 5 s
        # default killed and restarted workers in a loop under load.
        "timeout_worker_healthcheck": 30,
        "log_level": "info",
    }


def listen_on(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``host:port`` and already listening, for :func:`serve`.

    ``port`` 0 lets the system choose a free port (``sock.getsockname()[1]`` tells which).
    ``SO_REUSEADDR`` as uvicorn sets it: a restart may reuse a port whose old connections are
    still closing, but never one another program listens on. Listening at once (not only
    binding) matters on Linux, where two sockets with that option may both bind a port until
    one of them listens.

    Raises
    ------
    OSError
        ``errno.EADDRINUSE`` when another program holds the port; others for an address this
        machine does not have or a port it may not use.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(2048)  # uvicorn's default backlog; it listens again with its own
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)  # --workers: the worker processes serve on it too
    return sock


def serve(
    app: Any,
    *,
    sock: socket.socket,
    workers: int,
    header_timeout_s: float,
) -> None:
    """Run uvicorn on the listening socket ``sock`` (:func:`listen_on`): ``app`` itself with
    one worker, else the ``app.main:create_served_app`` factory in ``workers`` processes (each
    builds its app from the TDBM_* environment)."""
    import uvicorn
    from uvicorn.config import STARTUP_FAILURE
    from uvicorn.supervisors import Multiprocess

    raise_open_file_limit()
    host, port = sock.getsockname()[:2]
    common: dict[str, Any] = {"host": host, "port": port, **uvicorn_options(header_timeout_s)}
    if workers > 1:
        os.environ[MASTER_PID_ENV] = str(os.getpid())
        os.environ["TDBM_HEADER_TIMEOUT_S"] = str(header_timeout_s)
        config = uvicorn.Config(
            "app.main:create_served_app", factory=True, workers=workers, **common
        )
        # What uvicorn.run does for workers, on our socket instead of one it binds itself.
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a server is stopped
            Multiprocess(config, sockets=[sock]).run()
        return
    config = uvicorn.Config(app, **common)
    server = uvicorn.Server(config)
    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a server is stopped
        server.run(sockets=[sock])
    if not server.started:  # as uvicorn.run: a failed start-up is a failed command
        raise SystemExit(STARTUP_FAILURE)
