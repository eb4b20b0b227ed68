"""The practice clip is recorded per participant (played to the end or not, seconds, when) and
appears in the exports; the favicon is served. Over HTTP, on SQLite and PostgreSQL."""

from __future__ import annotations

import csv
import io
from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.models import PracticeView
from app.services.exports import RESPONSE_COLUMNS


def start(client: TestClient, pid: str) -> None:
    r = client.post(
        "/survey/consent", data={"consent": "yes", "PROLIFIC_PID": pid}, follow_redirects=False
    )
    assert r.status_code == 303 and r.headers["location"] == "/survey/instructions"


def leave_practice(client: TestClient, **form: str) -> None:
    r = client.post("/survey/practice", data=form, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/survey/clip"


def test_practice_played_to_the_end_is_recorded_once(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    start(client, "p-1")
    before = datetime.now(UTC)
    # The clips last 2 s: 1.2 s played is within the 1 s slack of the end.
    leave_practice(client, clip_id=imported_clips[0], watched_s="1.2", played_to_end="1")
    # A second visit (the instructions page as a reminder) does not overwrite the first.
    leave_practice(client, clip_id=imported_clips[0], watched_s="0", played_to_end="0")
    (row,) = db_session.scalars(select(PracticeView)).all()
    assert (row.clip_id, row.played_to_end, row.watched_s) == (imported_clips[0], True, 1.2)
    assert before - timedelta(seconds=1) <= row.created_at <= datetime.now(UTC)


def test_practice_not_played_to_the_end_is_recorded_as_no(
    client: TestClient, app: Any, imported_clips: list[str], db_session: Session
) -> None:
    cases = {
        "short": {"clip_id": imported_clips[0], "watched_s": "0.9", "played_to_end": "1"},
        "no-ended-event": {"clip_id": imported_clips[0], "watched_s": "2.0"},
        "garbage": {"clip_id": "no-such-clip", "watched_s": "NaN", "played_to_end": "1"},
        "no-clip": {},
    }
    for pid, form in cases.items():
        with TestClient(app, base_url="https://testserver") as other:
            start(other, pid)
            leave_practice(other, **form)
    rows = db_session.execute(
        select(PracticeView.participant_id, PracticeView.played_to_end, PracticeView.watched_s)
    ).all()
    assert len(rows) == 4
    assert all(played is False for _, played, _ in rows)
    assert sorted(w for _, _, w in rows) == [0.0, 0.0, 0.9, 2.0]
    nulls = db_session.scalars(select(PracticeView).where(PracticeView.clip_id.is_(None))).all()
    assert len(nulls) == 2  # the unknown clip id and the missing one


def test_practice_without_a_participant_stores_nothing(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    r = client.post("/survey/practice", data={"watched_s": "2"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/"
    assert db_session.scalars(select(PracticeView)).all() == []


def test_exports_carry_the_practice_columns(
    client: TestClient, app: Any, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    answers = {k: "1" for k in BEHAVIOR_KEYS} | {k: "0" for k in ATTENTION_KEYS}

    def rate_first_clip(c: TestClient) -> None:
        page = c.get("/survey/clip")
        clip_id = page.text.split('name="clip_id" value="', 1)[1].split('"', 1)[0]
        r = c.post(
            "/survey/clip",
            data=answers | {"clip_id": clip_id, "watched_s": "2.0"},
            follow_redirects=False,
        )
        assert r.status_code == 303

    start(client, "with-practice")
    leave_practice(client, clip_id=imported_clips[1], watched_s="2.0", played_to_end="1")
    rate_first_clip(client)
    with TestClient(app, base_url="https://testserver") as skipper:
        start(skipper, "skipped-practice")
        rate_first_clip(skipper)  # went straight to the clips: no practice row

    rows = client.get("/api/v1/responses?format=json", headers=admin_headers).json()
    by_pid = {r["external_id"]: r for r in rows}
    assert by_pid["with-practice"]["practice_played_to_end"] is True
    assert by_pid["with-practice"]["practice_watched_s"] == 2.0
    assert datetime.fromisoformat(by_pid["with-practice"]["practice_at"]).tzinfo is not None
    skipped = by_pid["skipped-practice"]
    assert [skipped[k] for k in ("practice_played_to_end", "practice_watched_s")] == [None, None]
    assert skipped["practice_at"] is None

    text = client.get("/api/v1/responses?format=csv", headers=admin_headers).text
    table = list(csv.DictReader(io.StringIO(text)))
    assert list(table[0]) == list(RESPONSE_COLUMNS)
    csv_by_pid = {r["external_id"]: r for r in table}
    assert csv_by_pid["with-practice"]["practice_played_to_end"] == "True"
    assert csv_by_pid["skipped-practice"]["practice_played_to_end"] == ""


def test_favicon_is_served(client: TestClient) -> None:
    ico = client.get("/favicon.ico")
    assert ico.status_code == 200 and ico.headers["content-type"] == "image/x-icon"
    # An ICO directory: reserved 0, type 1 (icon), at least one image.
    assert ico.content[:4] == b"\x00\x00\x01\x00" and int.from_bytes(ico.content[4:6], "little")
    svg = client.get("/static/favicon.svg")
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
