"""The survey in headless Chromium (Playwright, Debian's chromium) against a live uvicorn:
one participant clicks through everything, one clip page by keyboard only, and 375 px wide.

Clips are real H.264 MP4s (the ``h264_mp4`` fixture, 2 s), so the video gate is the browser's
own ``ended`` event, not a stand-in.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.models import Participant, PlaybackEvent, Response
from app.services.questions import AGREEMENT_SCALE, ATTENTION_SCALE

pytestmark = [pytest.mark.browser, pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)]

AGREE = dict(AGREEMENT_SCALE)
AMOUNT = dict(ATTENTION_SCALE)
GATE_TIMEOUT_MS = 30_000


@pytest.fixture
def server(
    live_server: Any, import_clips: Any, write_manifest: Any, tmp_path: Path, h264_mp4: Path
) -> Any:
    import_clips(write_manifest(tmp_path / "clips", 4, video=h264_mp4, duration_s=2.0))
    return live_server(clips_per_participant=3, attention_checks=1)


#: Records, in the page, the gate's state when the DOM is ready and at the moment the Next
#: button changes, with how far the video had played then: proof that the button opened only
#: once the clip had played to its end, whatever the speed of the machine.
GATE_RECORDER = """
window.__gate = [];
document.addEventListener("DOMContentLoaded", () => {
  const next = document.getElementById("next-button");
  const video = document.getElementById("clip-video");
  if (!next || !video) return;
  const played = () => (video.played.length ? video.played.end(video.played.length - 1) : 0);
  window.__gate.push({at: "load", next: next.disabled,
                      answers: document.getElementById("answers").disabled, played: played()});
  new MutationObserver(() => window.__gate.push(
    {at: "change", next: next.disabled, played: played(), duration: video.duration}
  )).observe(next, {attributes: true, attributeFilter: ["disabled"]});
});
"""


def _gate_was_closed_until_the_end(page: Any) -> None:
    log = page.evaluate("() => window.__gate")
    assert log[0]["at"] == "load" and log[0]["next"] and log[0]["answers"], log
    opened = [e for e in log if e["at"] == "change" and not e["next"]]
    assert opened, log
    assert opened[0]["played"] >= opened[0]["duration"] - 0.05, log


def _wait_for_gate(page: Any) -> None:
    page.wait_for_function(
        "() => !document.getElementById('next-button').disabled", timeout=GATE_TIMEOUT_MS
    )
    played = page.evaluate(
        """() => { const v = document.getElementById('clip-video');
                   return {loop: v.loop, end: v.played.length ? v.played.end(0) : 0,
                           duration: v.duration}; }"""
    )
    assert played["loop"] is True
    assert played["end"] >= played["duration"] - 0.1, played


def _answer_by_clicking(page: Any, behavior: int, attention: int) -> None:
    for key in BEHAVIOR_KEYS:
        page.locator(f"#q-{key}").get_by_label(AGREE[behavior], exact=True).check()
    for key in ATTENTION_KEYS:
        page.locator(f"#q-{key}").get_by_label(AMOUNT[attention], exact=True).check()
    check = page.locator("#q-attention_check")
    if check.count():
        wanted = re.search(r"\u201c(.+?)\u201d", check.locator("legend").inner_text())
        assert wanted is not None
        check.get_by_label(wanted.group(1), exact=True).check()


def test_one_participant_completes_the_survey_by_clicking(
    server: Any, browser: Any, db_session: Session
) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    context.add_init_script(GATE_RECORDER)
    page = context.new_page()
    page.goto(f"{server.url}/survey/start?PROLIFIC_PID=pw-1&STUDY_ID=st-1&SESSION_ID=se-1")
    assert page.get_by_role("heading", name="Information and consent").is_visible()
    page.get_by_role("button", name="I agree, start the study").click()

    page.wait_for_url("**/survey/instructions")
    _wait_for_gate(page)
    _gate_was_closed_until_the_end(page)
    _answer_by_clicking(page, 0, 0)
    page.get_by_role("button", name="Start the survey").click()

    chosen = {1: (3, 2), 2: (-1, -2), 3: (0, 1)}
    for index in (1, 2, 3):
        page.wait_for_url("**/survey/clip")
        assert page.locator("#progress-text").inner_text() == f"Clip {index} of 3"
        _wait_for_gate(page)
        _gate_was_closed_until_the_end(page)
        _answer_by_clicking(page, *chosen[index])
        page.locator("#next-button").click()

    page.wait_for_url("**/survey/complete")
    code = page.locator("#completion-code").inner_text().strip()
    context.close()

    participant = db_session.scalars(select(Participant)).one()
    assert (participant.external_id, participant.study_id, participant.session_id) == (
        "pw-1",
        "st-1",
        "se-1",
    )
    assert participant.completion_code == code and participant.completed_at is not None
    rows = db_session.scalars(select(Response).order_by(Response.id)).all()
    assert len(rows) == 3  # the practice clip is not stored
    for row, (behavior, attention) in zip(rows, chosen.values(), strict=True):
        assert [getattr(row, k) for k in BEHAVIOR_KEYS] == [behavior] * 6
        assert [getattr(row, k) for k in ATTENTION_KEYS] == [attention] * 4
        assert 1.0 <= row.watched_s <= 4.0
    checked = [r for r in rows if r.check_value is not None]
    assert len(checked) == 1 and checked[0].check_answer == checked[0].check_value
    assert db_session.scalars(select(PlaybackEvent)).all() == []


def test_one_clip_page_is_completed_by_keyboard_only(
    live_server: Any,
    import_clips: Any,
    write_manifest: Any,
    tmp_path: Path,
    h264_mp4: Path,
    browser: Any,
    db_session: Session,
) -> None:
    import_clips(write_manifest(tmp_path / "clips", 2, video=h264_mp4, duration_s=2.0))
    server = live_server(clips_per_participant=1)
    page = browser.new_page()
    page.goto(f"{server.url}/survey/start?PROLIFIC_PID=kb-1")
    page.get_by_role("button", name="I agree, start the study").focus()
    page.keyboard.press("Enter")
    page.wait_for_url("**/survey/instructions")
    page.goto(f"{server.url}/survey/clip")
    _wait_for_gate(page)
    # From the top of the page: Tab reaches each radio group, ArrowRight picks its second
    # option, Tab moves on; after the tenth group Tab reaches the Next button.
    page.evaluate("() => document.activeElement && document.activeElement.blur()")
    for key in (*BEHAVIOR_KEYS, *ATTENTION_KEYS):
        page.keyboard.press("Tab")
        focused = page.evaluate("() => document.activeElement.outerHTML.slice(0, 120)")
        assert f'name="{key}"' in focused, focused
        page.keyboard.press("ArrowRight")
    page.keyboard.press("Tab")
    assert page.evaluate("() => document.activeElement.id") == "next-button"
    page.keyboard.press("Enter")
    page.wait_for_url("**/survey/complete")
    page.close()

    row = db_session.scalars(select(Response)).one()
    assert [getattr(row, k) for k in BEHAVIOR_KEYS] == [-2] * 6  # second of −3…3
    assert [getattr(row, k) for k in ATTENTION_KEYS] == [-1] * 4  # second of −2…2


def test_pages_have_no_horizontal_scroll_at_375_px(server: Any, browser: Any) -> None:
    context = browser.new_context(
        viewport={"width": 375, "height": 740}, is_mobile=True, has_touch=True
    )
    page = context.new_page()
    overflow = "() => document.documentElement.scrollWidth - window.innerWidth"
    page.goto(f"{server.url}/survey/start?PROLIFIC_PID=narrow-1")
    assert page.evaluate(overflow) <= 0, "consent page"
    page.get_by_role("button", name="I agree, start the study").click()
    page.wait_for_url("**/survey/instructions")
    assert page.evaluate(overflow) <= 0, "instructions page"
    page.goto(f"{server.url}/survey/clip")
    assert page.evaluate(overflow) <= 0, "clip page before unlock"
    _wait_for_gate(page)
    assert page.evaluate(overflow) <= 0, "clip page after unlock"
    box = page.locator("#clip-video").bounding_box()
    assert box is not None and box["width"] <= 375
    page.goto(f"{server.url}/dashboard")
    assert page.evaluate(overflow) <= 0, "dashboard login"
    context.close()


def test_playback_error_is_logged_from_the_page(
    live_server: Any,
    import_clips: Any,
    write_manifest: Any,
    tmp_path: Path,
    browser: Any,
    db_session: Session,
) -> None:
    # Placeholder bytes are not a playable video: the page must report it.
    import_clips(write_manifest(tmp_path / "broken", 1, duration_s=2.0))
    server = live_server(clips_per_participant=1)
    page = browser.new_page()
    page.goto(f"{server.url}/survey/start?PROLIFIC_PID=err-1")
    page.get_by_role("button", name="I agree, start the study").click()
    page.goto(f"{server.url}/survey/clip")
    page.wait_for_function(
        "() => document.getElementById('gate-status').textContent.includes('could not be played')",
        timeout=GATE_TIMEOUT_MS,
    )
    assert page.locator("#next-button").is_disabled()
    page.close()
    events = db_session.scalars(select(PlaybackEvent)).all()
    assert events and {e.kind for e in events} >= {"error"}
    assert all(e.clip_id == "clip-000" for e in events)
