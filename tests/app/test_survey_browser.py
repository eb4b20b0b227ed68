"""Chromium-only survey checks against a live site (one per module, tests/helpers/livesite.py):
a clip page done by keyboard only, the phone layout at 375×740, and clips that cannot play.

The whole survey in all three engines is in test_survey_engines.py.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from browsers import PlaywrightPage
from livesite import LiveSite, clip_manifest, live_site
from sqlalchemy import select

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.models import Participant, PlaybackEvent, PracticeView
from app.models import ResponseRow as Response

pytestmark = pytest.mark.browser

GATE_TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def site(survey_clips: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSite]:
    with live_site(tmp_path_factory.mktemp("chromium"), survey_clips, clips_per_participant=3) as s:
        yield s


@pytest.fixture(scope="module")
def broken_site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSite]:
    """Clips whose files are not video at all: every page must say so and log it."""
    folder = tmp_path_factory.mktemp("broken")
    not_a_video = folder / "not-a-video.mp4"
    not_a_video.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)))
    manifest = clip_manifest(folder / "clips", not_a_video, 2, duration_s=2.0)
    with live_site(folder / "site", manifest, clips_per_participant=1) as s:
        yield s


def participant_id(site: LiveSite, pid: str) -> str:
    with site.session() as db:
        return db.scalars(select(Participant.id).where(Participant.external_id == pid)).one()


def start(page: Any, site: LiveSite, pid: str) -> None:
    page.goto(f"{site.url}/survey/start?PROLIFIC_PID={pid}")
    page.get_by_role("button", name="I agree, start the study").click()
    page.wait_for_url("**/survey/instructions")


def wait_for_gate(page: Any) -> None:
    page.wait_for_function(
        "() => !document.getElementById('next-button').disabled", timeout=GATE_TIMEOUT_MS
    )


def test_one_clip_page_is_completed_by_keyboard_only(browser: Any, site: LiveSite) -> None:
    page = PlaywrightPage(browser).page
    try:
        page.goto(f"{site.url}/survey/start?PROLIFIC_PID=kb-1")
        page.get_by_role("button", name="I agree, start the study").focus()
        page.keyboard.press("Enter")
        page.wait_for_url("**/survey/instructions")
        page.goto(f"{site.url}/survey/clip")
        wait_for_gate(page)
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
        page.wait_for_function(
            "() => document.getElementById('progress-text').textContent === 'Clip 2 of 3'"
        )
    finally:
        page.context.close()
    with site.session() as db:
        row = db.scalars(
            select(Response).where(Response.participant_id == participant_id(site, "kb-1"))
        ).one()
    assert [getattr(row, k) for k in BEHAVIOR_KEYS] == [-2] * 6  # second of −3…3
    assert [getattr(row, k) for k in ATTENTION_KEYS] == [-1] * 4  # second of −2…2


#: For the question ``q``: the boxes of the video, the question and the Next button once the
#: participant has scrolled the question into view (as little as needed).
LAYOUT = """(q) => {
  const box = (el) => { const r = el.getBoundingClientRect();
                        return {top: r.top, bottom: r.bottom, left: r.left, right: r.right}; };
  const question = document.getElementById(q);
  question.scrollIntoView({block: "nearest"});
  return {video: box(document.getElementById("video-box")), question: box(question),
          next: box(document.getElementById("next-button")), height: window.innerHeight,
          overflow: document.documentElement.scrollWidth - window.innerWidth};
}"""


def test_phone_layout_keeps_the_clip_the_question_and_next_on_screen(
    browser: Any, site: LiveSite
) -> None:
    context = browser.new_context(
        viewport={"width": 375, "height": 740}, is_mobile=True, has_touch=True
    )
    page = context.new_page()
    overflow = "() => document.documentElement.scrollWidth - window.innerWidth"
    try:
        page.goto(f"{site.url}/survey/start?PROLIFIC_PID=narrow-1")
        assert page.evaluate(overflow) <= 0, "consent page"
        page.get_by_role("button", name="I agree, start the study").click()
        page.wait_for_url("**/survey/instructions")
        assert page.evaluate(overflow) <= 0, "instructions page"
        page.goto(f"{site.url}/survey/clip")
        assert page.evaluate(overflow) <= 0, "clip page before unlock"
        # Next is on screen from the start, without scrolling.
        nxt = page.locator("#next-button").bounding_box()
        assert nxt is not None and nxt["y"] >= 0 and nxt["y"] + nxt["height"] <= 740
        wait_for_gate(page)
        for key in (*BEHAVIOR_KEYS, *ATTENTION_KEYS):
            at = page.evaluate(LAYOUT, f"q-{key}")
            assert at["overflow"] <= 0, key
            video, question, next_ = at["video"], at["question"], at["next"]
            # The whole clip, the whole question and Next, all at once, in that order.
            assert video["top"] >= 0 and video["right"] <= 375, (key, at)
            assert question["top"] >= video["bottom"] - 1, (key, at)
            assert question["bottom"] <= next_["top"] + 1, (key, at)
            assert next_["bottom"] <= at["height"], (key, at)
        page.goto(f"{site.url}/dashboard")
        assert page.evaluate(overflow) <= 0, "dashboard login"
    finally:
        context.close()


def test_clips_that_cannot_play_are_logged_and_the_practice_does_not_block(
    browser: Any, broken_site: LiveSite
) -> None:
    page = PlaywrightPage(browser).page
    try:
        start(page, broken_site, "err-1")
        # The practice clip fails: the page says so and lets the participant go on.
        page.wait_for_function(
            "() => document.getElementById('gate-status').textContent.includes('could not be')",
            timeout=GATE_TIMEOUT_MS,
        )
        assert page.evaluate("() => document.getElementById('answers').disabled")
        page.locator("#next-button").click()
        page.wait_for_url("**/survey/clip")
        # A rating clip that fails keeps its questions locked.
        page.wait_for_function(
            "() => document.getElementById('gate-status').textContent.includes('could not be')",
            timeout=GATE_TIMEOUT_MS,
        )
        assert page.locator("#next-button").is_disabled()
        assert page.evaluate("() => document.getElementById('answers').disabled")
    finally:
        page.context.close()
    pid = participant_id(broken_site, "err-1")
    with broken_site.session() as db:
        events = db.scalars(select(PlaybackEvent).where(PlaybackEvent.participant_id == pid)).all()
        practice = db.get(PracticeView, pid)
    assert {e.kind for e in events} == {"error"}
    assert len(events) >= 2 and all(e.clip_id is not None for e in events)  # both pages
    assert practice is not None and practice.played_to_end is False
