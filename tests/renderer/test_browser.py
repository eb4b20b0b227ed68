"""A real browser plays a rendered clip: Debian's Chromium, headless, over HTTP."""

from __future__ import annotations

import functools
import json
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

import pytest

from analysis.tracks import Tracks
from renderer.clips import render_clips

pytestmark = pytest.mark.browser

SECONDS, FPS = 3.0, 30


class QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - stdlib name
        pass


@pytest.fixture(scope="module")
def served_clip(traffic_tracks: Tracks, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    out = tmp_path_factory.mktemp("served")
    manifest = render_clips(
        [traffic_tracks], out, n=1, seconds=SECONDS, fps=FPS, size=(320, 180), workers=1
    )
    clip = json.loads(manifest.read_text())["clips"][0]
    (out / "index.html").write_text(
        "<!doctype html><html><body>"
        f'<video id="v" src="{clip["video"]}" poster="{clip["poster"]}" '
        'muted autoplay playsinline preload="auto"></video></body></html>'
    )
    server = ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(QuietHandler, directory=str(out))
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/index.html"
    finally:
        server.shutdown()
        server.server_close()


def test_chromium_plays_the_clip(browser: object, served_clip: str) -> None:
    page = browser.new_page()  # type: ignore[attr-defined]
    try:
        page.goto(served_clip)
        page.wait_for_function(
            "() => { const v = document.getElementById('v');"
            " return v.error !== null || v.readyState >= 3; }",
            timeout=20_000,
        )
        state = page.evaluate(
            "() => { const v = document.getElementById('v');"
            " return {ready: v.readyState, duration: v.duration,"
            " error: v.error && v.error.code, width: v.videoWidth, height: v.videoHeight}; }"
        )
    finally:
        page.close()
    assert state["error"] is None
    assert state["ready"] >= 3
    assert abs(state["duration"] - SECONDS) <= 1 / FPS
    assert (state["width"], state["height"]) == (320, 180)
