"""The dashboard's mapping panel in a real browser against a live server (Playwright, chromium):
logged in through the login form, on the real /dashboard page, under its Content-Security-Policy
(the panel's script and style are static files, and the refit sends the page's CSRF token)."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import uvicorn
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.main import create_app
from app.models import FitRow, Participant
from app.models import ResponseRow as Response

pytestmark = pytest.mark.browser


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def live_server(make_settings: Any) -> Iterator[tuple[str, str]]:
    settings = make_settings(secure_cookies=False)
    port = _free_port()
    server = uvicorn.Server(
        uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}", settings.admin_token.get_secret_value()
    finally:
        server.should_exit = True
        thread.join(10)


def _insert_ratings(engine: Any, clip_ids: list[str], n_participants: int) -> None:
    rng = np.random.default_rng(0)
    with Session(engine) as session, session.begin():
        for p in range(n_participants):
            session.add(
                Participant(
                    id=f"p{p}", token_hash="0" * 64, completion_code="C", platform="api", seed=0
                )
            )
        session.flush()
        for p in range(n_participants):
            for c in clip_ids:
                values = {k: int(rng.integers(-3, 4)) for k in BEHAVIOR_KEYS}
                values |= {k: int(rng.integers(-2, 3)) for k in ATTENTION_KEYS}
                session.add(Response(participant_id=f"p{p}", clip_id=c, watched_s=15.0, **values))


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_panel_refits_and_shows_tables_and_figures(
    live_server, browser, engine, tmp_path, import_clips, write_manifest
):
    base, token = live_server
    import_clips(write_manifest(tmp_path / "clips", 8))
    _insert_ratings(engine, [f"clip-{i:03d}" for i in range(8)], 6)
    context = browser.new_context()
    page = context.new_page()
    violations: list[str] = []
    page.on(
        "console", lambda m: violations.append(m.text) if "Content Security" in m.text else None
    )
    page.goto(f"{base}/dashboard")
    page.fill("#token", token)
    page.click("button[type=submit]")
    page.get_by_text("No fit yet").wait_for()

    page.fill("input[name=behavior_features]", "v_nei,v_avg")
    page.fill("input[name=attention_features]", "v_nei")
    page.click("#tdbm-fit-refit-button")
    page.get_by_text("stored.").wait_for(timeout=30_000)
    with Session(engine) as session:
        fit_id = session.scalar(select(func.max(FitRow.id)))
        assert session.scalar(select(func.count()).select_from(FitRow)) == 1
    assert page.get_by_text(f"Fit {fit_id}", exact=False).first.is_visible()
    assert page.get_by_text("feature set paper", exact=False).first.is_visible()
    captions = page.locator("#tdbm-fit-body caption").all_inner_texts()
    assert any(c.startswith("Behaviour map") and "bootstrap 95 %" in c for c in captions)
    assert "Cross-validation and inter-rater reliability" in captions
    # Row 'aggressive' of the behaviour table: two slopes and an intercept with intervals.
    first_row = page.locator("#tdbm-fit-body table").first.locator("tr").nth(1)
    assert first_row.locator("th").inner_text() == "aggressive"
    assert first_row.locator("td").count() == 3
    for image in page.locator("#tdbm-fit-body img").all():  # lazy: loaded once in view
        image.scroll_into_view_if_needed()
    page.wait_for_function(
        "() => [...document.querySelectorAll('#tdbm-fit-body img')]"
        ".every(i => i.complete && i.naturalWidth > 0)",
        timeout=30_000,
    )
    assert page.locator("#tdbm-fit-body img").count() == 3

    page.fill("input[name=behavior_features]", "speed")
    page.click("#tdbm-fit-refit-button")
    alert = page.locator("#tdbm-fit-error")
    alert.wait_for(state="visible")
    assert "422" in alert.inner_text() and "unknown feature" in alert.inner_text()

    # The extended set is chosen in the form; these clips' manifests carry only the ten.
    page.fill("input[name=behavior_features]", "")
    page.select_option("select[name=feature_set]", "extended")
    page.click("#tdbm-fit-refit-button")
    page.wait_for_function(
        "() => document.querySelector('#tdbm-fit-error').textContent.includes('extended')"
    )
    assert "have no 'extended' features" in alert.inner_text()
    # A penalised method is chosen in the form and named in the header.
    page.select_option("select[name=feature_set]", "paper")
    page.select_option("select[name=method]", "ridge")
    page.click("#tdbm-fit-refit-button")
    page.get_by_text(f"Fit {fit_id + 1} stored.").wait_for(timeout=30_000)
    assert page.get_by_text("method ridge", exact=False).first.is_visible()
    assert violations == []
    context.close()
