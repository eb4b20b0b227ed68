"""Retake docs/figures/demo_dashboard.png, the README's picture of the researcher dashboard.

The dashboard's three fit figures are lazy-loaded images, so a screenshot taken as soon as the
page has loaded shows them broken. This script logs in through the login form, scrolls the page
to its end so every lazy image is requested, waits until every ``<img>`` has decoded
(``naturalWidth > 0``), and only then takes the full-page screenshot.

Run the demo first, with a token of your choice, and wait for its line "fit 1 on ... responses":

    TDBM_ADMIN_TOKEN=<token of 32+ characters> .venv/bin/tdbm demo --out /tmp/demo --port 8765
    .venv/bin/python docs/figures/make_dashboard_picture.py --url http://127.0.0.1:8765 \\
        --token <the same token>

Needs Playwright (the ``test`` extra) and a Chromium: Debian's ``/usr/bin/chromium`` by default.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from playwright.sync_api import sync_playwright

HERE = Path(__file__).resolve().parent
OUT = HERE / "demo_dashboard.png"
ALL_IMAGES_DECODED = "() => [...document.images].every(i => i.complete && i.naturalWidth > 0)"


def main() -> None:
    parser = argparse.ArgumentParser(description="Retake docs/figures/demo_dashboard.png.")
    parser.add_argument("--url", default="http://127.0.0.1:8765", help="the demo's address")
    parser.add_argument("--token", required=True, help="the demo's admin token")
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="browser executable")
    parser.add_argument("--out", type=Path, default=OUT, help="PNG to write")
    args = parser.parse_args()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=args.chromium)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(f"{args.url}/dashboard")
        page.fill("#token", args.token)
        page.click("button[type=submit]")
        page.wait_for_selector("figure img", timeout=30_000)  # the fit panel is drawn by script
        # Lazy images load only near the viewport: scroll down in steps, then back up.
        height = page.evaluate("document.body.scrollHeight")
        for _ in range(0, height + 900, 600):
            page.mouse.wheel(0, 600)
            page.wait_for_timeout(150)
        page.evaluate("window.scrollTo(0, 0)")
        page.wait_for_function(ALL_IMAGES_DECODED, timeout=30_000)
        page.screenshot(path=str(args.out), full_page=True)
        browser.close()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
