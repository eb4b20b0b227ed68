"""Server-rendered pages over HTTP: consent, platform ids, resume, form answers, completion,
playback-error log, and the dashboard's login. Markup is read with an HTML parser
(BeautifulSoup), so the tests check elements and attributes, not how the template spells them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bs4 import BeautifulSoup, Tag
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.main import create_app
from app.models import Participant, PlaybackEvent
from app.models import ResponseRow as Response
from app.services.questions import AGREEMENT_SCALE, ATTENTION_SCALE
from app.web.pages import completion_link

PROLIFIC = "/survey/start?PROLIFIC_PID=pid-42&STUDY_ID=study-1&SESSION_ID=sess-9"


def html(text: str) -> BeautifulSoup:
    return BeautifulSoup(text, "html.parser")


def one(page: BeautifulSoup | Tag, selector: str) -> Tag:
    found = page.select(selector)
    assert len(found) == 1, f"{selector!r}: {len(found)} elements"
    return found[0]


def hidden_fields(page: BeautifulSoup | Tag) -> dict[str, str]:
    return {str(i["name"]): str(i.get("value", "")) for i in page.select("input[type=hidden]")}


def text_of(page: BeautifulSoup, selector: str) -> str:
    return one(page, selector).get_text(" ", strip=True)


def consent(client: TestClient, start_url: str = PROLIFIC) -> None:
    page = client.get(start_url)
    assert page.status_code == 200
    form = one(html(page.text), "form[action='/survey/consent']")
    r = client.post(
        "/survey/consent", data=hidden_fields(form) | {"consent": "yes"}, follow_redirects=False
    )
    assert r.status_code == 303 and r.headers["location"] == "/survey/instructions"


def form_answers(page: str, **over: Any) -> dict[str, Any]:
    form = one(html(page), "form#clip-form")
    data: dict[str, Any] = {"clip_id": hidden_fields(form)["clip_id"], "watched_s": "2.05"}
    data |= {k: "1" for k in BEHAVIOR_KEYS} | {k: "-1" for k in ATTENTION_KEYS}
    data.update(over)
    return data


def dashboard_login(client: TestClient, token: str) -> Any:
    """Log in through the form as a browser does: the login page's CSRF cookie and field."""
    page = html(client.get("/dashboard").text)
    fields = hidden_fields(one(page, "form[action='/dashboard/login']"))
    return client.post("/dashboard/login", data=fields | {"token": token}, follow_redirects=False)


def test_consent_page_shows_the_researchers_text(
    make_settings: Any, tmp_path: Path, imported_clips: list[str]
) -> None:
    text = tmp_path / "consent.txt"
    text.write_text("# Our study\n\nWe are <b>testing</b>.\n\n- one\n- two\n")
    with TestClient(create_app(make_settings(consent_file=text)), base_url="https://t") as c:
        page = html(c.get("/").text)
    body = one(page, ".consent-text")
    assert [h.get_text() for h in body.select("h2")] == ["Our study"]
    assert [li.get_text() for li in body.select("ul > li")] == ["one", "two"]
    assert body.select("b") == []  # escaped, never raw HTML
    assert one(body, "p").get_text() == "We are <b>testing</b>."


def test_declining_stores_nothing(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    r = client.post("/survey/consent", data={"consent": "no", "PROLIFIC_PID": "x"})
    assert r.status_code == 200 and "chose not to take part" in text_of(html(r.text), "main")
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
    page = html(client.get("/survey/start?assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE&hitId=H").text)
    assert "previewing" in text_of(page, "[role=status]")
    agree = one(page, "button[name=consent][value=yes]")
    assert agree.has_attr("disabled")
    assert not one(page, "button[name=consent][value=no]").has_attr("disabled")


def test_clip_page_has_the_papers_scales_and_gate(
    client: TestClient, imported_clips: list[str]
) -> None:
    consent(client)
    page = html(client.get("/survey/clip").text)
    assert text_of(page, "#progress-text") == "Clip 1 of 3"
    video = one(page, "video#clip-video")
    assert all(video.has_attr(a) for a in ("muted", "autoplay", "playsinline"))
    assert not video.has_attr("controls")
    assert one(page, "fieldset#answers").has_attr("disabled")
    assert one(page, "#next-button").has_attr("disabled")
    assert "needs JavaScript" in one(page, "noscript").get_text()
    for key in BEHAVIOR_KEYS:
        group = one(page, f"fieldset#q-{key}")
        assert group.legend is not None
        assert group.legend.get_text() == f"The driver of the red car is {key}."
        labels = [s.get_text() for s in group.select("label.option > span")]
        assert labels == [label for _, label in AGREEMENT_SCALE]
        values = [int(i["value"]) for i in group.select("input[type=radio]")]
        assert values == [value for value, _ in AGREEMENT_SCALE] == list(range(-3, 4))
    for key in ATTENTION_KEYS:
        group = one(page, f"fieldset#q-{key}")
        assert [s.get_text() for s in group.select("label.option > span")] == [
            label for _, label in ATTENTION_SCALE
        ]
        assert {i["name"] for i in group.select("input[type=radio]")} == {key}
    assert len(page.select("input[type=radio]")) == 6 * 7 + 4 * 5


def test_form_flow_stores_each_answer_and_resumes(
    client: TestClient, imported_clips: list[str], db_session: Session, app: Any
) -> None:
    consent(client)
    assert "Practice clip" in [
        h.get_text() for h in html(client.get("/survey/instructions").text).select("h2")
    ]
    first = client.get("/survey/clip").text
    r = client.post("/survey/clip", data=form_answers(first), follow_redirects=False)
    assert r.status_code == 303
    assert len(db_session.scalars(select(Response)).all()) == 1  # stored at once, not at the end
    second = html(client.get("/survey/clip").text)
    assert text_of(second, "#progress-text") == "Clip 2 of 3"
    # The full platform link from another browser (PROLIFIC_PID with its SESSION_ID) resumes at
    # clip 2; the first clip is not shown again and no second participant is made.
    with TestClient(app, base_url="https://testserver") as other:
        again = other.get(PROLIFIC, follow_redirects=True)
        assert text_of(html(again.text), "#progress-text") == "Clip 2 of 3"
    db_session.expire_all()
    assert len(db_session.scalars(select(Participant)).all()) == 1


def test_a_bare_prolific_id_from_another_browser_takes_over_nothing(
    client: TestClient, imported_clips: list[str], db_session: Session, app: Any
) -> None:
    consent(client)
    client.post("/survey/clip", data=form_answers(client.get("/survey/clip").text))
    before = db_session.scalars(select(Participant)).one()
    for link in (
        "/survey/start?PROLIFIC_PID=pid-42",  # no SESSION_ID at all
        "/survey/start?PROLIFIC_PID=pid-42&STUDY_ID=study-1",
    ):
        with TestClient(app, base_url="https://testserver") as stranger:
            r = stranger.get(link, follow_redirects=False)
            assert r.status_code == 409 and "tdbm_participant" not in r.headers.get(
                "set-cookie", ""
            )
            page = html(r.text)
            assert one(page, "h1").get_text() == "You have already started this study"
            assert "SESSION_ID" in text_of(page, "main")
            # Nor can the consent form be posted with the bare id to get a session.
            posted = stranger.post(
                "/survey/consent",
                data={"consent": "yes", "PROLIFIC_PID": "pid-42"},
                follow_redirects=False,
            )
            assert posted.status_code == 409 and "set-cookie" not in posted.headers
            assert stranger.get("/survey/clip", follow_redirects=False).headers["location"] == "/"
    db_session.expire_all()
    after = db_session.scalars(select(Participant)).one()  # nothing started
    assert after.token_hash == before.token_hash  # nothing revoked
    assert text_of(html(client.get("/survey/clip").text), "#progress-text") == "Clip 2 of 3"


def test_a_new_session_id_for_a_known_prolific_id_starts_nothing(
    client: TestClient, imported_clips: list[str], db_session: Session, app: Any
) -> None:
    # One platform id is one participant: a second attempt would be a duplicate rating set.
    consent(client)
    with TestClient(app, base_url="https://testserver") as other:
        link = "/survey/start?PROLIFIC_PID=pid-42&STUDY_ID=study-1&SESSION_ID=sess-10"
        assert other.get(link).status_code == 409
        ids = {"PROLIFIC_PID": "pid-42", "STUDY_ID": "study-1", "SESSION_ID": "sess-10"}
        r = other.post("/survey/consent", data={**ids, "consent": "yes"})
        assert r.status_code == 409 and "tdbm_participant" not in r.headers.get("set-cookie", "")
    sessions = sorted(p.session_id for p in db_session.scalars(select(Participant)))
    assert sessions == ["sess-9"]
    # The first browser is still the first participant.
    assert text_of(html(client.get("/survey/clip").text), "#progress-text") == "Clip 1 of 3"


def test_mturk_resume_needs_the_assignment_id(
    client: TestClient, imported_clips: list[str], app: Any
) -> None:
    consent(client, "/survey/start?workerId=W7&assignmentId=A7&hitId=H7")
    with TestClient(app, base_url="https://testserver") as other:
        assert other.get("/survey/start?workerId=W7").status_code == 409
        resumed = other.get("/survey/start?workerId=W7&assignmentId=A7", follow_redirects=False)
        assert resumed.status_code == 303 and "tdbm_participant" in resumed.headers["set-cookie"]


def test_form_missing_answer_rerenders_with_choices_kept(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    consent(client)
    page = client.get("/survey/clip").text
    data = form_answers(page)
    del data["far"]
    r = client.post("/survey/clip", data=data)
    assert r.status_code == 422 and "far" in text_of(html(r.text), "[role=alert]")
    kept = html(r.text)
    assert one(kept, "input[name=aggressive][value='1']").has_attr("checked")
    assert not one(kept, "input[name=aggressive][value='2']").has_attr("checked")
    short = client.post("/survey/clip", data=form_answers(page, watched_s="0.3"))
    assert short.status_code == 422
    assert "watch the whole clip" in text_of(html(short.text), "[role=alert]")
    assert db_session.scalars(select(Response)).all() == []


def test_completion_page_shows_code_and_redirect(
    make_settings: Any, imported_clips: list[str], db_session: Session
) -> None:
    settings = make_settings(completion_url="https://app.prolific.com/submissions/complete")
    with TestClient(create_app(settings), base_url="https://testserver") as c:
        consent(c)
        for _ in range(3):
            c.post("/survey/clip", data=form_answers(c.get("/survey/clip").text))
        done = html(c.get("/survey/clip").text)
    participant = db_session.scalars(select(Participant)).one()
    assert participant.completed_at is not None
    assert text_of(done, "#completion-code") == participant.completion_code
    link = f"https://app.prolific.com/submissions/complete?cc={participant.completion_code}"
    # The link, and the countdown to it that static/complete.js runs (no timed meta refresh).
    anchor = one(done, "a#completion-link")
    assert (anchor["href"], anchor["data-redirect-seconds"]) == (link, "10")
    assert done.select("meta[http-equiv=refresh]") == []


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
    token = admin_headers["Authorization"][7:]
    assert client.get("/dashboard").status_code == 401
    assert dashboard_login(client, "wrong").status_code == 401
    r = dashboard_login(client, token)
    assert r.status_code == 303
    cookie = next(c for c in r.headers.get_list("set-cookie") if c.startswith("tdbm_admin="))
    assert all(flag in cookie.lower() for flag in ("httponly", "secure", "samesite=strict"))
    assert token not in cookie  # the cookie names a session; it is not the token
    page = client.get("/dashboard")
    assert page.status_code == 200
    assert "Participants started" in [dt.get_text() for dt in html(page.text).select("dt")]
    # the cookie also opens the JSON API (the fit panel fetches with it)
    assert client.get("/api/v1/clips").status_code == 200
    client.cookies.clear()
    assert client.get("/dashboard", headers=admin_headers).status_code == 200


def _stat(page: BeautifulSoup, stat: str) -> str:
    return text_of(page, f"dd#stat-{stat}")


def test_dashboard_counts_and_histogram(
    client: TestClient, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    consent(client)
    client.post("/survey/clip", data=form_answers(client.get("/survey/clip").text, aggressive="3"))
    page = html(client.get("/dashboard?key=aggressive", headers=admin_headers).text)
    assert (_stat(page, "started"), _stat(page, "responses"), _stat(page, "completed")) == (
        "1",
        "1",
        "0",
    )
    rows = {
        one(tr, "th[scope=row]").get_text(strip=True): [td.get_text(strip=True) for td in tr("td")]
        for tr in page.select("table.hist tbody tr")
    }
    assert sorted(rows) == imported_clips
    rated = [cells for cells in rows.values() if cells[0] == "1"]
    # one clip has n=1, mean 3.00, and its single count in the +3 column (the last)
    assert len(rated) == 1 and rated[0][1] == "3.00" and rated[0][2:] == ["0"] * 6 + ["1"]
    bars = [int(r["width"]) for r in page.select("table.hist svg.bar rect")]
    assert sorted(bars)[-1] == 40 and sum(bars) == 40  # the bar is drawn with SVG, not style=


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
        page = html(c.get("/dashboard", headers=admin_headers).text)
    assert _stat(page, "checks-failed") == "2 / 6"
    assert _stat(page, "participants-failing") == "1"
    assert _stat(page, "completed") == "2"


def test_playback_events_are_capped_per_participant(
    client: TestClient, imported_clips: list[str], db_session: Session, monkeypatch: Any
) -> None:
    from app.services import responses as survey

    monkeypatch.setattr(survey, "MAX_EVENTS_PER_PARTICIPANT", 3)
    consent(client)
    for _ in range(5):
        assert client.post("/survey/events", json={"kind": "stalled"}).status_code == 204
    assert len(db_session.scalars(select(PlaybackEvent)).all()) == 3
