"""A real browser plays a rendered clip to its end: Chromium, Firefox and WebKit, over HTTP.

The clip is the renderer's own output (H.264 Constrained Baseline, yuv420p, faststart); each
engine must decode it, report the right duration and size, and fire ``ended`` after playing
the whole of it.
"""

from __future__ import annotations

import functools
import json
import threading
from collections.abc import Callable, Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

from analysis.tracks import Tracks
from renderer.clips import ClipsSettings, render_clips

pytestmark = pytest.mark.browser

SECONDS, FPS, SIZE = 3.0, 30, (320, 180)

#: Records what the page saw; an external file, as the survey's pages do (no inline script).
RECORDER_JS = """
window.__clip = {ended: false, error: null, endedAt: null};
const v = document.getElementById("v");
v.addEventListener("ended", () => {
  window.__clip.ended = true;
  window.__clip.endedAt = v.currentTime;
});
v.addEventListener("error", () => { window.__clip.error = v.error ? v.error.code : -1; });
v.play().catch(e => { window.__clip.error = e.name; });
"""


class QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - stdlib name
        pass


@pytest.fixture(scope="module")
def served_clip(traffic_tracks: Tracks, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    out = tmp_path_factory.mktemp("served")
    manifest = render_clips(
        [traffic_tracks], out, ClipsSettings.of(n=1, seconds=SECONDS, fps=FPS, size=SIZE, workers=1)
    )
    clip = json.loads(manifest.read_text())["clips"][0]
    (out / "recorder.js").write_text(RECORDER_JS)
    (out / "index.html").write_text(
        "<!doctype html><html lang='en'><head><title>clip</title></head><body>"
        f'<video id="v" src="{clip["video"]}" poster="{clip["poster"]}" '
        'muted autoplay playsinline preload="auto"></video>'
        '<script src="recorder.js"></script></body></html>'
    )
    server = ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(QuietHandler, directory=str(out))
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def test_clip_plays_to_its_end_with_the_right_duration(
    engine_page: Callable[[str], Any], served_clip: str
) -> None:
    page = engine_page(served_clip)
    try:
        page.goto(f"{served_clip}/index.html")
        page.wait("window.__clip && (window.__clip.ended || window.__clip.error !== null)", 30)
        state = page.js(
            "{seen: window.__clip, duration: document.getElementById('v').duration,"
            " width: document.getElementById('v').videoWidth,"
            " height: document.getElementById('v').videoHeight,"
            " played: Array.from({length: document.getElementById('v').played.length},"
            "   (_, i) => [document.getElementById('v').played.start(i),"
            "              document.getElementById('v').played.end(i)])}"
        )
    finally:
        page.close()
    assert state["seen"]["error"] is None, state
    assert state["seen"]["ended"] is True
    assert abs(state["duration"] - SECONDS) <= 1 / FPS, state
    assert (state["width"], state["height"]) == SIZE
    # The whole clip was played, from its start to its end.
    (start, end), *_ = state["played"]
    assert start <= 1 / FPS and end >= SECONDS - 1 / FPS, state
