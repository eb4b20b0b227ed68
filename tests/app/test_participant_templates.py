"""The participant pages keep every script and style in static/ files, so a strict
Content-Security-Policy (no 'unsafe-inline') can hold: no inline <script>, no <style>, no
style="" and no on…="" attributes, in any branch of any participant template."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import pytest

TEMPLATES = Path(__file__).resolve().parents[2] / "app" / "templates"
PARTICIPANT_TEMPLATES = (
    "base.html",
    "consent.html",
    "instructions.html",
    "clip.html",
    "_video.html",
    "_questions.html",
    "complete.html",
    "declined.html",
    "message.html",
)


class InlineFinder(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []
        self._script_without_src = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        names = {k.lower(): v for k, v in attrs}
        for name in names:
            if name.startswith("on"):
                self.found.append(f"<{tag} {name}=…>")
            if name == "style":
                self.found.append(f"<{tag} style=…>")
        if tag == "style":
            self.found.append("<style>")
        if tag == "script":
            self._script_without_src = "src" not in names
        if tag == "meta" and (names.get("http-equiv") or "").lower() == "refresh":
            self.found.append("<meta http-equiv=refresh> (a timed redirect: WCAG 2.2.1)")

    def handle_data(self, data: str) -> None:
        if self._script_without_src and data.strip():
            self.found.append(f"inline <script>: {data.strip()[:60]}")

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._script_without_src = False


@pytest.mark.parametrize("name", PARTICIPANT_TEMPLATES)
def test_template_has_no_inline_script_or_style(name: str) -> None:
    finder = InlineFinder()
    finder.feed((TEMPLATES / name).read_text(encoding="utf-8"))
    assert finder.found == [], f"{name}: {finder.found}"


def test_finder_sees_each_kind_of_inline_code() -> None:
    finder = InlineFinder()
    finder.feed(
        '<p style="color:red" onclick="x()">a</p><style>p{}</style><script>go()</script>'
        '<script src="/static/ok.js"></script><meta http-equiv="Refresh" content="5;url=/">'
    )
    assert len(finder.found) == 5, finder.found
