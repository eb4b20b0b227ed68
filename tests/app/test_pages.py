"""Server-rendered pages over HTTP: consent, platform ids, resume, form answers, completion,
playback-error log, and the dashboard's login cookie."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.main import create_app
from app.models import Participant, PlaybackEvent, Response
from app.services.questions import AGREEMENT_SCALE, ATTENTION_SCALE
from app.web.pages import completion_link

PROLIFIC = "/survey/start?PROLIFIC_PID=pid-42&STUDY_ID=study-1&SESSION_ID=sess-9"


def consent(client: TestClient, start_url: str = PROLIFIC) -> None:
    page = client.get(start_url)
    assert page.status_code == 200
    hidden = dict(re.findall(r'type="hidden" name="(\w+)" value="([^"]*)"', page.text))
    r = client.post("/survey/consent", data=hidden | {"consent": "yes"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/survey/instructions"


def form_answers(page: str, **over: Any) -> dict[str, Any]:
    clip_id = re.search(r'name="clip_id" value="([^"]+)"', page)
    assert clip_id is not None
    data: dict[str, Any] = {"clip_id": clip_id.group(1), "watched_s": "2.05"}
    data |= {k: "1" for k in BEHAVIOR_KEYS} | {k: "-1" for k in ATTENTION_KEYS}
    data.update(over)
    return data


def test_consent_page_shows_the_researchers_text(
    make_settings: Any, tmp_path: Path, imported_clips: list[str]
) -> None:
    text = tmp_path / "consent.txt"
    text.write_text("# Our study\n\nWe are <b>testing</b>.\n\n- one\n- two\n")
    with TestClient(create_app(make_settings(consent_file=text)), base_url="https://t") as c:
        page = c.get("/").text
    assert "<h2>Our study</h2>" in page and "<li>two</li>" in page
    assert "We are &lt;b&gt;testing&lt;/b&gt;." in page  # escaped, never raw HTML


def test_declining_stores_nothing(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    r = client.post("/survey/consent", data={"consent": "no", "PROLIFIC_PID": "x"})
    assert r.status_code == 200 and "chose not to take part" in r.text
    assert db_session.scalars(select(Participant)).all() == []


def test_start_records_prolific_and_mturk_ids(
    client: TestClient, imported_clips: list[str], db_session: Session, app: Any
) -> None:
    consent(client)
    with TestClient(app, base_url="https://testserver") as other:
        consent(other, "/survey/start?workerId=W1&assignmentId=A1&hitId=H1")
    rows = {p.platform: p for p in db_session.scalars(select(Participant))}
    assert (
        rows["prolific"].external_id,
        rows["prolific"].study_id,
        rows["prolific"].session_id,
    ) == ("pid-42", "study-1", "sess-9")
    assert (rows["mturk"].worker_id, rows["mturk"].assignment_id, rows["mturk"].hit_id) == (
        "W1",
        "A1",
        "H1",
    )


def test_mturk_preview_cannot_start(client: TestClient, imported_clips: list[str]) -> None:
    page = client.get("/survey/start?assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE&hitId=H")
    assert "previewing" in page.text and re.search(
        r'value="yes" class="primary"\s+disabled', page.text
    )


def test_clip_page_has_the_papers_scales_and_gate(
    client: TestClient, imported_clips: list[str]
) -> None:
    consent(client)
    page = client.get("/survey/clip").text
    assert "Clip 1 of 3" in page
    assert re.search(r"<video[^>]*\bmuted\b[^>]*\bautoplay\b[^>]*\bplaysinline\b", page)
    assert '<fieldset class="answers" id="answers" disabled>' in page
    assert re.search(r'id="next-button" disabled', page)
    assert "<noscript>" in page and "needs JavaScript" in page
    for _, label in AGREEMENT_SCALE + ATTENTION_SCALE:
        assert f"<span>{label}</span>" in page
    assert page.count('type="radio"') == 6 * 7 + 4 * 5
    for key in BEHAVIOR_KEYS:
        assert f"The driver of the red car is {key}." in page


def test_form_flow_stores_each_answer_and_resumes(
    client: TestClient, imported_clips: list[str], db_session: Session, app: Any
) -> None:
    consent(client)
    assert "Practice clip" in client.get("/survey/instructions").text
    first = client.get("/survey/clip").text
    r = client.post("/survey/clip", data=form_answers(first), follow_redirects=False)
    assert r.status_code == 303
    assert len(db_session.scalars(select(Response)).all()) == 1  # stored at once, not at the end
    second = client.get("/survey/clip").text
    assert "Clip 2 of 3" in second
    # Same link from another browser: resumes at clip 2 (and the first is not shown again).
    with TestClient(app, base_url="https://testserver") as other:
        again = other.get(PROLIFIC, follow_redirects=True)
        assert "Clip 2 of 3" in again.text
    db_session.expire_all()
    assert len(db_session.scalars(select(Participant)).all()) == 1


def test_form_missing_answer_rerenders_with_choices_kept(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    consent(client)
    page = client.get("/survey/clip").text
    data = form_answers(page)
    del data["far"]
    r = client.post("/survey/clip", data=data)
    assert r.status_code == 422 and "far" in r.text
    assert re.search(r'name="aggressive" value="1"[^>]*checked', r.text)
    short = client.post("/survey/clip", data=form_answers(page, watched_s="0.3"))
    assert short.status_code == 422 and "watch the whole clip" in short.text
    assert db_session.scalars(select(Response)).all() == []


def test_completion_page_shows_code_and_redirect(
    make_settings: Any, imported_clips: list[str], db_session: Session
) -> None:
    settings = make_settings(completion_url="https://app.prolific.com/submissions/complete")
    with TestClient(create_app(settings), base_url="https://testserver") as c:
        consent(c)
        for _ in range(3):
            c.post("/survey/clip", data=form_answers(c.get("/survey/clip").text))
        done = c.get("/survey/clip")
    participant = db_session.scalars(select(Participant)).one()
    assert participant.completed_at is not None
    assert participant.completion_code in done.text
    link = f"https://app.prolific.com/submissions/complete?cc={participant.completion_code}"
    # The link, and the countdown to it that static/complete.js runs (no timed meta refresh).
    assert f'href="{link}" id="completion-link" data-redirect-seconds="10"' in done.text


def test_completion_link_forms() -> None:
    assert completion_link("https://x/done?a=1", "AB") == "https://x/done?a=1&cc=AB"
    assert completion_link("https://x/{code}/ok", "A B") == "https://x/A%20B/ok"


def test_playback_errors_are_logged_per_participant_and_clip(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    consent(client)
    clip_id = form_answers(client.get("/survey/clip").text)["clip_id"]
    r = client.post(
        "/survey/events", json={"clip_id": clip_id, "kind": "error", "detail": "code 4"}
    )
    assert r.status_code == 204
    event = db_session.scalars(select(PlaybackEvent)).one()
    participant = db_session.scalars(select(Participant)).one()
    assert (event.participant_id, event.clip_id, event.kind, event.detail) == (
        participant.id,
        clip_id,
        "error",
        "code 4",
    )
    assert client.post("/survey/events", json={"kind": "Bad Kind"}).status_code == 422


def test_dashboard_login_cookie_and_bearer(
    client: TestClient, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    assert client.get("/dashboard").status_code == 401
    assert client.post("/dashboard/login", data={"token": "wrong"}).status_code == 401
    r = client.post(
        "/dashboard/login",
        data={"token": admin_headers["Authorization"][7:]},
        follow_redirects=False,
    )
    cookie = r.headers["set-cookie"].lower()
    assert all(flag in cookie for flag in ("httponly", "secure", "samesite=strict"))
    page = client.get("/dashboard")
    assert page.status_code == 200 and "Participants started" in page.text
    # the cookie also opens the JSON API (the fit panel fetches with it)
    assert client.get("/api/v1/clips").status_code == 200
    client.cookies.clear()
    assert client.get("/dashboard", headers=admin_headers).status_code == 200


def test_dashboard_counts_and_histogram(
    client: TestClient, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    consent(client)
    client.post("/survey/clip", data=form_answers(client.get("/survey/clip").text, aggressive="3"))
    page = client.get("/dashboard?key=aggressive", headers=admin_headers).text
    assert re.search(r'id="stat-started">1<', page) and re.search(r'id="stat-responses">1<', page)
    assert re.search(r'id="stat-completed">0<', page)
    # one clip has n=1 with its single count under +3
    assert re.search(r"<td>1</td><td>3\.00</td>", page)


def test_dashboard_counts_attention_check_failures(
    make_settings: Any, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    from tests.app.test_survey_api import answer, start

    settings = make_settings(attention_checks=3, clips_per_participant=3)
    with TestClient(create_app(settings), base_url="https://testserver") as c:
        for wrong in (0, 2):  # the second participant fails two of their three checks
            pid, auth, _ = start(c)
            for i in range(3):
                nxt = c.get(f"/api/v1/participants/{pid}/next", headers=auth).json()
                value = nxt["attention_check"]["instructed_value"]
                body = answer(pid, nxt["clip_id"], attention_check=-value if i < wrong else value)
                assert c.post("/api/v1/responses", json=body, headers=auth).status_code == 201
        page = c.get("/dashboard", headers=admin_headers).text
    assert re.search(r'id="stat-checks-failed">2 / 6<', page)
    assert re.search(r'id="stat-participants-failing">1<', page)
    assert re.search(r'id="stat-completed">2<', page)


def test_playback_events_are_capped_per_participant(
    client: TestClient, imported_clips: list[str], db_session: Session, monkeypatch: Any
) -> None:
    from app.services import survey

    monkeypatch.setattr(survey, "MAX_EVENTS_PER_PARTICIPANT", 3)
    consent(client)
    for _ in range(5):
        assert client.post("/survey/events", json={"kind": "stalled"}).status_code == 204
    assert len(db_session.scalars(select(PlaybackEvent)).all()) == 3
