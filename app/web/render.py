"""Jinja2 set-up shared by the survey pages and the dashboard, plus the consent-text renderer."""

from __future__ import annotations

from pathlib import Path

from fastapi.templating import Jinja2Templates
from markupsafe import Markup, escape

__all__ = ["TEMPLATES_DIR", "render_plain_text", "templates"]

TEMPLATES_DIR = Path(__file__).resolve().parents[1] / "templates"
templates = Jinja2Templates(directory=TEMPLATES_DIR)


def render_plain_text(text: str) -> Markup:
    """The researcher's consent file as HTML: ``# `` headings, ``- `` lists, blank-line paragraphs.

    Everything is escaped, so the file cannot inject markup or scripts into the page.
    """
    html: list[str] = []
    for block in text.strip().split("\n\n"):
        lines = [line.rstrip() for line in block.strip().splitlines() if line.strip()]
        if not lines:
            continue
        if len(lines) == 1 and lines[0].startswith("# "):
            html.append(f"<h2>{escape(lines[0][2:].strip())}</h2>")
        elif all(line.lstrip().startswith("- ") for line in lines):
            items = "".join(f"<li>{escape(line.lstrip()[2:])}</li>" for line in lines)
            html.append(f"<ul>{items}</ul>")
        else:
            html.append(f"<p>{escape(' '.join(line.strip() for line in lines))}</p>")
    return Markup("\n".join(html))
