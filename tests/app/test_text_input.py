"""Control characters in any text input: a 422 naming the field, the same on both databases,
and nothing stored (app.text)."""

from __future__ import annotations

import json
from typing import Any
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import Participant, PlaybackEvent
from app.text import normalise_platform_id
from tests.app.test_survey_api import start

#: NUL, another C0 control, DEL, a C1 control (NEL) and a lone surrogate.
JSON = {"Content-Type": "application/json"}
BAD = ["a\x00b", "a\x1fb", "a\x7fb", "a\x85b", "a\ud800b"]


def _field_of(r: Any) -> tuple[str, ...]:
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert "control character" in item["msg"]
    return tuple(item["loc"])


def _participants(db_session: Session) -> int:
    db_session.expire_all()
    return db_session.scalar(select(func.count()).select_from(Participant)) or 0


@pytest.mark.parametrize("bad", BAD[:4])  # a URL cannot carry a lone surrogate
def test_query_strings_and_paths_with_control_characters_are_422(
    client: TestClient, imported_clips: list[str], db_session: Session, bad: str
) -> None:
    r = client.get("/survey/start", params={"PROLIFIC_PID": bad, "SESSION_ID": "s"})
    assert _field_of(r) == ("query", "PROLIFIC_PID")
    r = client.get("/survey/start", params={"STUDY_ID": "ok", bad: "x"})
    assert _field_of(r)[0] == "query"
    pid, auth, _ = start(client)
    r = client.get(f"/api/v1/participants/{quote(bad)}/next", headers=auth)
    assert _field_of(r) == ("path", "path")
    assert _participants(db_session) == 1


@pytest.mark.parametrize("field", ["external_id", "study_id", "session_id", "worker_id"])
@pytest.mark.parametrize("bad", BAD)
def test_json_bodies_with_control_characters_are_422_naming_the_field(
    client: TestClient, imported_clips: list[str], db_session: Session, field: str, bad: str
) -> None:
    # json.dumps escapes the surrogate as "\ud800", as a JSON client would send it.
    r = client.post("/api/v1/participants", content=json.dumps({field: bad}), headers=JSON)
    assert _field_of(r) == ("body", field)
    assert _participants(db_session) == 0


@pytest.mark.parametrize("bad", BAD[:4])
def test_consent_forms_with_control_characters_are_422_naming_the_field(
    client: TestClient, imported_clips: list[str], db_session: Session, bad: str
) -> None:
    data = {"PROLIFIC_PID": bad, "SESSION_ID": "s1", "consent": "yes"}
    r = client.post("/survey/consent", data=data)
    assert _field_of(r) == ("form", "PROLIFIC_PID")
    assert _participants(db_session) == 0


@pytest.mark.parametrize("field", ["detail", "clip_id"])
def test_events_with_control_characters_are_422_naming_the_field(
    client: TestClient, imported_clips: list[str], db_session: Session, field: str
) -> None:
    pid, auth, _ = start(client)
    body = {"kind": "stalled", field: "x\x00y"}
    r = client.post(f"/api/v1/participants/{pid}/events", json=body, headers=auth)
    assert _field_of(r) == ("body", field)
    # The pages' own event route (the participant's cookie) answers the same.
    client.cookies.set("tdbm_participant", auth["Authorization"][7:])
    r = client.post("/survey/events", json=body)
    assert _field_of(r) == ("body", field)
    # Tabs and line breaks are text, not control: a multi-line detail is stored.
    ok = {"kind": "stalled", "detail": "line 1\n\tline 2"}
    assert client.post(f"/api/v1/participants/{pid}/events", json=ok, headers=auth).is_success
    db_session.expire_all()
    assert db_session.scalars(select(PlaybackEvent.detail)).all() == ["line 1\n\tline 2"]


def test_a_cookie_carrying_nul_is_no_participant_not_a_500(
    client: TestClient, imported_clips: list[str]
) -> None:
    # Python's cookie parser turns a quoted "\000" into NUL; PostgreSQL would refuse it.
    client.cookies.set("tdbm_participant", '"a\\000b.token"')
    r = client.get("/survey/clip", follow_redirects=False)
    assert (r.status_code, r.headers["location"]) == (303, "/")


@pytest.mark.parametrize(
    ("raw", "platform", "stored"),
    [
        ("  5f3e1c2b9a8d7e6f5a4b3c2d  ", "prolific", "5f3e1c2b9a8d7e6f5a4b3c2d"),
        ("5F3E1C2B9A8D7E6F5A4B3C2D", "prolific", "5f3e1c2b9a8d7e6f5a4b3c2d"),
        ("５f3e1c2b9a8d7e6f5a4b3c2d", "prolific", "5f3e1c2b9a8d7e6f5a4b3c2d"),  # full-width 5
        ("5f3e\u200b1c2b9a8d7e6f5a4b3c2d\ufeff", "prolific", "5f3e1c2b9a8d7e6f5a4b3c2d"),
        ("Panel-User-7", "prolific", "Panel-User-7"),  # not Prolific's shape: case kept
        (" a1b2c3d4e5f6g7 ", "mturk", "A1B2C3D4E5F6G7"),
        ("\u200b \u2060", "prolific", None),
    ],
)
def test_platform_ids_normalise_by_the_documented_rule(
    raw: str, platform: str, stored: str | None
) -> None:
    assert normalise_platform_id(raw, platform=platform) == stored
