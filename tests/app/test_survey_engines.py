"""The whole survey in three browser engines: Chromium, Firefox (Gecko) and WebKit.

One live site per module (tests/helpers/livesite.py: real uvicorn, SQLite, the renderer's own
960×540 H.264 clips of the sample traffic). In each engine a new participant:

* gives consent, watches the practice clip to its ``ended`` event, rates every clip, and gets
  the completion code; the rows are then checked in the database (responses, the practice
  record, completion);
* never sees the questions open before the clip has played to its end, and each clip reports
  its true duration (2 s);
* passes axe-core (pinned, from tests/package-lock.json) with no serious or critical
  violation on every participant page: consent, instructions with the practice clip, clip
  page, completion;
* leaves only after the server has stored the last answer: its acknowledgement is held back
  1.5 s, and the completion page and the redirect to the study platform both come after it,
  with nothing lost;
* gets no 4xx/5xx answer for anything the pages load (the favicon included).

Then, in Firefox and WebKit with an autoplay policy that refuses even muted video (Chromium
always lets muted video autoplay, whatever ``--autoplay-policy`` says, so it cannot refuse
ours): the large "Tap to play" control appears, the questions stay locked until the clip has
played to its end after the tap, and the refusal is stored as a playback event.

``TDBM_SCREENSHOT_DIR=docs/figures`` saves the clip page of each engine as
``survey_clip_<engine>.png`` (the screenshots in docs/survey.md).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from browsers import (
    AXE_JS,
    PlaywrightPage,
    SeleniumPage,
    axe_violations,
    firefox_driver,
    running,
    webkit_driver,
)
from livesite import LiveSite, Platform, live_site, platform_server
from sqlalchemy import select

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.models import Participant, PlaybackEvent, PracticeView
from app.models import ResponseRow as Response
from app.web import pages

pytestmark = pytest.mark.browser

N_CLIPS = 3
DURATION_S = 2.0
HOLD_S = 1.5
REDIRECT_S = 2

#: Records, from the moment it runs, the gate's state and how far the video had played when
#: the Next button changed: proof that it opened only once the clip had played to its end.
GATE_RECORDER = """
(() => {
  const next = document.getElementById("next-button");
  const video = document.getElementById("clip-video");
  const played = () => (video.played.length ? video.played.end(video.played.length - 1) : 0);
  const ranges = () => Array.from({length: video.played.length},
                                  (_, i) => [video.played.start(i), video.played.end(i)]);
  window.__gate = {start: {next: next.disabled,
                           answers: document.getElementById("answers").disabled},
                   opened: null};
  new MutationObserver(() => {
    if (!next.disabled && !window.__gate.opened)
      window.__gate.opened = {played: played(), duration: video.duration, ranges: ranges()};
  }).observe(next, {attributes: true, attributeFilter: ["disabled"]});
})();
"""


#: Samples what the page shows every 50 ms (into sessionStorage, which survives the
#: navigation), then submits the form from a timer.
SAVING_SAMPLER = """
sessionStorage.setItem("tdbm-test-saving", "[]");
const sample = () => {
  const log = JSON.parse(sessionStorage.getItem("tdbm-test-saving"));
  const text = (id) => (document.getElementById(id) || {}).textContent || null;
  log.push({t: Date.now() / 1000, path: location.pathname, button: text("next-button"),
            status: text("gate-status")});
  sessionStorage.setItem("tdbm-test-saving", JSON.stringify(log));
};
sample();
setInterval(sample, 50);
setTimeout(() => document.getElementById("next-button").click(), 0);
"""


@pytest.fixture(scope="module")
def platform() -> Iterator[Platform]:
    with platform_server() as p:
        yield p


@pytest.fixture(scope="module")
def site(
    survey_clips: Path, platform: Platform, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveSite]:
    # The app runs in this process: a shorter countdown to the platform keeps the tests quick.
    with (
        pytest.MonkeyPatch.context() as mp,
        live_site(
            tmp_path_factory.mktemp("engines"),
            survey_clips,
            clips_per_participant=N_CLIPS,
            attention_checks=1,
            completion_url=platform.url,
        ) as s,
    ):
        mp.setattr(pages, "COMPLETION_REDIRECT_S", REDIRECT_S)
        yield s


@pytest.fixture(scope="module")
def axe_installed() -> Path:
    if not AXE_JS.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{AXE_JS} is required in CI: run `npm ci --prefix tests`")
        pytest.skip(f"{AXE_JS} is absent (npm ci --prefix tests)")
    return AXE_JS


def no_serious_axe_violations(page: Any, where: str) -> None:
    found = [v for v in axe_violations(page) if v["impact"] in ("serious", "critical")]
    assert found == [], f"{page.engine}, {where}: {found}"


def path_is(page: Any, path: str, timeout_s: float = 20) -> None:
    page.wait(f"location.pathname === {path!r} && document.readyState === 'complete'", timeout_s)


def watch_to_the_end(page: Any) -> dict[str, Any]:
    """Wait until the clip has opened the questions; check it played to its end first."""
    page.run(GATE_RECORDER)
    start = page.js("window.__gate.start")
    assert start == {"next": True, "answers": True}, (page.engine, start)
    page.wait("window.__gate.opened !== null", 30)
    gate = page.js(
        "{opened: window.__gate.opened, loop: document.getElementById('clip-video').loop,"
        " answers: document.getElementById('answers').disabled}"
    )
    opened = gate["opened"]
    assert abs(opened["duration"] - DURATION_S) <= 1 / 30, (page.engine, opened)
    assert opened["played"] >= opened["duration"] - 0.05, (page.engine, opened)
    assert gate["loop"] is True and gate["answers"] is False
    return opened


def answer(page: Any, behavior: int, attention: int) -> None:
    for key in BEHAVIOR_KEYS:
        page.click(f"#q-{key} input[value='{behavior}']")
    for key in ATTENTION_KEYS:
        page.click(f"#q-{key} input[value='{attention}']")
    # The instructed-response item names the label to pick: “Disagree” -> its radio's value.
    wanted = page.js(
        "(() => { const q = document.getElementById('q-attention_check'); if (!q) return null;"
        " const label = q.querySelector('legend').textContent.match(/\\u201c(.+?)\\u201d/)[1];"
        " return Array.from(q.querySelectorAll('label')).find("
        "   l => l.textContent.trim() === label).querySelector('input').value; })()"
    )
    if wanted is not None:
        page.click(f"#q-attention_check input[value='{wanted}']")


def test_participant_completes_the_survey_and_leaves_only_after_the_last_save(
    engine_page: Callable[[str], Any], site: LiveSite, platform: Platform, axe_installed: Path
) -> None:
    page = engine_page(site.url)
    engine = page.engine
    pid = f"{engine}-1"
    t_start = time.time()
    chosen = {1: (3, 2), 2: (-1, -2), 3: (0, 1)}
    try:
        page.goto(f"{site.url}/survey/start?PROLIFIC_PID={pid}&STUDY_ID=st-1&SESSION_ID=se-1")
        assert page.js("document.querySelector('h1').textContent") == "Information and consent"
        no_serious_axe_violations(page, "consent page")
        page.click("button[name=consent][value=yes]")

        path_is(page, "/survey/instructions")
        watch_to_the_end(page)
        no_serious_axe_violations(page, "instructions page (practice clip)")
        answer(page, 0, 0)
        page.click("#next-button")

        for index in range(1, N_CLIPS + 1):
            page.wait(
                "document.getElementById('progress-text') && document.getElementById("
                f"'progress-text').textContent === 'Clip {index} of {N_CLIPS}'"
                " && document.readyState === 'complete'"
            )
            watch_to_the_end(page)
            if index == 1:
                no_serious_axe_violations(page, "clip page")
                if os.environ.get("TDBM_SCREENSHOT_DIR"):
                    page.js("window.scrollTo(0, 0)")
                    page.screenshot(
                        Path(os.environ["TDBM_SCREENSHOT_DIR"]) / f"survey_clip_{engine}.png"
                    )
            answer(page, *chosen[index])
            if index < N_CLIPS:
                page.click("#next-button")
                continue
            # The last answer: the server stores it, then holds its acknowledgement back. The
            # page samples what it shows every 50 ms into sessionStorage (which outlives the
            # navigation), then clicks Finish from a timer so no driver blocks on the click.
            site.log.hold_clip_post_s = HOLD_S
            try:
                t_click = time.time()
                page.run(SAVING_SAMPLER)
                path_is(page, "/survey/complete")
            finally:
                site.log.hold_clip_post_s = 0.0
        samples = page.js("JSON.parse(sessionStorage.getItem('tdbm-test-saving'))")

        code = page.js("document.getElementById('completion-code').textContent.trim()")
        no_serious_axe_violations(page, "completion page")
        redirect = page.js(
            "{status: document.getElementById('redirect-status').textContent,"
            " stay: !document.getElementById('stay-button').hidden}"
        )
        assert redirect["stay"] and f"in {REDIRECT_S} seconds" in redirect["status"], redirect
        page.wait(f"location.href.startsWith({platform.url!r})", REDIRECT_S + 10)
    finally:
        page.close()

    # The last POST was answered only after the hold, and the browser asked for the next page
    # (which led to the completion page) and reached the platform only after that answer.
    hits = [h for h in site.log.hits if h.sent_at >= t_start]
    posts = [h for h in hits if (h.method, h.path) == ("POST", "/survey/clip")]
    assert len(posts) == N_CLIPS and all(h.status == 303 for h in posts)
    stored_at, answered_at = site.log.stored_at[-1], posts[-1].sent_at
    assert t_click < stored_at and answered_at - stored_at >= HOLD_S - 0.05
    later = [h for h in hits if h.sent_at > stored_at and h.method == "GET"]
    assert later and all(h.sent_at >= answered_at for h in later)
    assert [h.path for h in later][:2] == ["/survey/clip", "/survey/complete"]
    # Until the answer came, the page stayed on the clip, saying it was saving.
    held = [x for x in samples if stored_at + 0.05 < x["t"] < answered_at - 0.05]
    assert len(held) >= 10, samples
    assert all(
        (x["path"], x["button"], x["status"]) == ("/survey/clip", "Saving…", "Saving your answers…")
        for x in held
    ), held
    returned = [t for c, t in platform.codes if c == code]
    assert returned and returned[0] > answered_at
    # Nothing the pages asked for was refused or missing (favicon, posters, videos, scripts).
    assert [(h.method, h.path, h.status) for h in hits if h.status >= 400] == []

    with site.session() as db:
        participant = db.scalars(select(Participant).where(Participant.external_id == pid)).one()
        assert (participant.study_id, participant.session_id) == ("st-1", "se-1")
        assert participant.completion_code == code and participant.completed_at is not None
        rows = db.scalars(
            select(Response).where(Response.participant_id == participant.id).order_by(Response.id)
        ).all()
        assert len(rows) == N_CLIPS  # the practice answers are not stored
        for row, (behavior, attention) in zip(rows, chosen.values(), strict=True):
            assert [getattr(row, k) for k in BEHAVIOR_KEYS] == [behavior] * 6
            assert [getattr(row, k) for k in ATTENTION_KEYS] == [attention] * 4
            assert DURATION_S - 0.05 <= row.watched_s <= 3 * DURATION_S
        checked = [r for r in rows if r.check_value is not None]
        assert len(checked) == 1 and checked[0].check_answer == checked[0].check_value
        practice = db.get(PracticeView, participant.id)
        assert practice is not None and practice.played_to_end is True
        assert practice.watched_s >= DURATION_S - 0.05
        events = db.scalars(
            select(PlaybackEvent).where(PlaybackEvent.participant_id == participant.id)
        ).all()
        # No error, no refusal. WebKit sometimes reports "stalled" (no data for 3 s: the short
        # clip was already fully fetched); that is logged for the researcher, not a failure.
        assert {e.kind for e in events} <= {"stalled"}, [(e.kind, e.detail) for e in events]


@pytest.mark.parametrize("engine", ["firefox", "webkit"])
def test_refused_autoplay_shows_a_tap_to_play_control_and_keeps_the_questions_locked(
    engine: str,
    site: LiveSite,
    request: pytest.FixtureRequest,
    axe_installed: Path,
) -> None:
    if engine == "firefox":
        start = functools.partial(firefox_driver, autoplay_blocked=True)
    else:
        display = request.getfixturevalue("virtual_display")
        start = functools.partial(webkit_driver, display, autoplay_blocked=True)
    pid = f"{engine}-autoplay-refused"
    with running(engine, start) as driver:
        page = SeleniumPage(driver, engine).fresh(site.url)
        page.goto(f"{site.url}/survey/start?PROLIFIC_PID={pid}")
        page.click("button[name=consent][value=yes]")
        tapped = []
        for where in ("/survey/instructions", "/survey/clip"):
            path_is(page, where)
            tapped.append(page.js("document.getElementById('clip-video').dataset.clipId"))
            page.wait("!document.getElementById('play-button').hidden", 15)
            # Longer than the clip: still nothing played, still locked.
            time.sleep(DURATION_S + 0.5)
            state = page.js(
                "(() => { const v = document.getElementById('clip-video');"
                " const b = document.getElementById('play-button').getBoundingClientRect();"
                " const box = document.getElementById('video-box').getBoundingClientRect();"
                " return {time: v.currentTime, paused: v.paused,"
                "  answers: document.getElementById('answers').disabled,"
                "  next: document.getElementById('next-button').disabled,"
                "  cover: (b.width * b.height) / (box.width * box.height), height: b.height,"
                "  focused: document.activeElement.id,"
                "  label: document.getElementById('play-button').textContent.trim()}; })()"
            )
            assert state["paused"] and state["time"] == 0, (engine, where, state)
            assert state["answers"] and state["next"], (engine, where, state)
            # Large: it covers the whole video, and keyboard users land on it.
            assert state["cover"] >= 0.99 and state["height"] >= 44, state
            assert state["label"] == "Tap to play the clip" and state["focused"] == "play-button"
            no_serious_axe_violations(page, f"{where} with the play control")
            page.click("#play-button")  # a real click: the user gesture the policy wants
            watch_to_the_end(page)
            answer(page, 1, 1)
            page.click("#next-button")
        page.wait("document.getElementById('progress-text').textContent === 'Clip 2 of 3'")

    with site.session() as db:
        participant = db.scalars(select(Participant).where(Participant.external_id == pid)).one()
        events = db.scalars(
            select(PlaybackEvent)
            .where(PlaybackEvent.participant_id == participant.id)
            .order_by(PlaybackEvent.id)
        ).all()
        # On each page tapped: one refusal, then the tap, named by the clip concerned (the
        # practice clip may also be a rated one; the clip 2 page, where the test stopped, may
        # have reported its refusal too).
        # "ended_missing": WebKitGTK with gstreamer1.0-plugins-bad (static/survey.js).
        per_clip = [(e.clip_id, e.kind) for e in events if e.kind != "ended_missing"]
        assert [k for _, k in per_clip].count("play_tapped") == len(tapped) == 2, per_clip
        for clip_id in set(tapped):
            assert per_clip.count((clip_id, "play_tapped")) == tapped.count(clip_id), per_clip
            blocked = per_clip.count((clip_id, "autoplay_blocked"))
            assert tapped.count(clip_id) <= blocked <= tapped.count(clip_id) + 1, per_clip
        kinds = [k for _, k in per_clip]
        assert kinds[:4] == ["autoplay_blocked", "play_tapped"] * 2, per_clip
        practice = db.get(PracticeView, participant.id)
        assert practice is not None and practice.played_to_end is True
        (row,) = db.scalars(select(Response).where(Response.participant_id == participant.id)).all()
        assert row.watched_s >= DURATION_S - 0.05


def test_a_clip_paused_before_its_end_shows_the_play_control(
    engine_page: Callable[[str], Any], site: LiveSite
) -> None:
    # As when the browser pauses the clip to save power or because the tab was hidden.
    page = engine_page(site.url)
    pid = f"{page.engine}-paused"
    page.goto(f"{site.url}/survey/start?PROLIFIC_PID={pid}")
    page.click("button[name=consent][value=yes]")
    path_is(page, "/survey/instructions")
    page.wait("document.getElementById('clip-video').currentTime > 0.4", 20)
    at = page.js(
        "(() => { const v = document.getElementById('clip-video'); v.pause();"
        " return v.currentTime; })()"
    )
    assert at < DURATION_S - 0.2, (page.engine, at)
    page.wait("!document.getElementById('play-button').hidden", 10)
    time.sleep(DURATION_S)  # longer than what was left of the clip: nothing moves on its own
    state = page.js(
        "({paused: document.getElementById('clip-video').paused,"
        " answers: document.getElementById('answers').disabled,"
        " status: document.getElementById('gate-status').textContent,"
        " focused: document.activeElement.id})"
    )
    assert state["paused"] and state["answers"], (page.engine, state)
    assert state["status"].startswith("The clip was paused") and state["focused"] == "play-button"
    page.click("#play-button")
    watch_to_the_end(page)
    with site.session() as db:
        participant = db.scalars(select(Participant).where(Participant.external_id == pid)).one()
        kinds = db.scalars(
            select(PlaybackEvent.kind).where(PlaybackEvent.participant_id == participant.id)
        ).all()
    # (WebKitGTK with gstreamer1.0-plugins-bad also logs "ended_missing": static/survey.js.)
    assert sorted(set(kinds) - {"ended_missing"}) == ["paused", "play_tapped"], (page.engine, kinds)
    assert kinds.count("paused") == kinds.count("play_tapped") == 1, (page.engine, kinds)


def test_participant_can_stay_on_the_completion_page(browser: Any, site: LiveSite) -> None:
    # A participant who rated everything (through the API) opens the completion page and
    # stops the countdown to the platform: a time limit they can turn off (WCAG 2.2.1).
    import httpx

    with httpx.Client(base_url=f"{site.url}/api/v1") as api:
        created = api.post("/participants", json={"external_id": "stays-1"}).json()
        auth = {"Authorization": f"Bearer {created['token']}"}
        while (
            nxt := api.get(f"/participants/{created['participant_id']}/next", headers=auth)
        ).status_code == 200:
            clip = nxt.json()
            body = {
                "participant_id": created["participant_id"],
                "clip_id": clip["clip_id"],
                "behavior": dict.fromkeys(BEHAVIOR_KEYS, 0),
                "attention": dict.fromkeys(ATTENTION_KEYS, 0),
                "watched_s": clip["duration_s"],
            }
            if clip.get("attention_check"):
                body["attention_check"] = clip["attention_check"]["instructed_value"]
            assert api.post("/responses", json=body, headers=auth).status_code == 201
    page = PlaywrightPage(browser)
    try:
        page.page.context.add_cookies(
            [{"name": "tdbm_participant", "value": created["token"], "url": site.url}]
        )
        page.goto(f"{site.url}/survey/complete")
        assert page.js("!document.getElementById('stay-button').hidden")
        page.click("#stay-button")
        assert "You will stay on this page" in page.js(
            "document.getElementById('redirect-status').textContent"
        )
        time.sleep(REDIRECT_S + 1)
        assert page.js("location.pathname") == "/survey/complete"
        assert page.js("document.activeElement.id") == "completion-link"
    finally:
        page.close()
