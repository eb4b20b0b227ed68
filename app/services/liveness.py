"""Is a server up yet: poll its health check until it answers, times out or exits.

The commands that start a server and then talk to it (``tdbm demo``, ``tdbm study simulate``)
wait with :func:`wait_until_up` before their first request.
"""

from __future__ import annotations

import subprocess
import time

__all__ = ["wait_until_up"]


def wait_until_up(
    url: str, *, timeout_s: float, process: subprocess.Popen[bytes] | None = None
) -> bool:
    """Poll ``url``/healthz until the app answers 200 (True), ``timeout_s`` passes or
    ``process`` (the server, when the caller started it) exits (False)."""
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            return False
        try:
            if httpx.get(f"{url}/healthz", timeout=2.0).status_code == 200:
                return True
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    return False
