"""The participant JSON API of DESIGN §10 end to end over HTTP, on every backend."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, text
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.models import Assignment, Participant
from app.models import ResponseRow as Response


def start(client: TestClient, **body: Any) -> tuple[str, dict[str, str], int]:
    r = client.post("/api/v1/participants", json=body or {"external_id": None})
    assert r.status_code == 201, r.text
    data = r.json()
    return data["participant_id"], {"Authorization": f"Bearer {data['token']}"}, data["clips_total"]


def answer(participant_id: str, clip_id: str, **over: Any) -> dict[str, Any]:
    body = {
        "participant_id": participant_id,
        "clip_id": clip_id,
        "behavior": {
            "aggressive": 2,
            "reckless": 1,
            "threatening": 0,
            "careful": -1,
            "cautious": -2,
            "timid": -3,
        },
        "attention": {"following": 2, "preceding": 1, "adjacent": 0, "far": -2},
        "watched_s": 2.0,
    }
    body.update(over)
    return body


def test_flow_rates_every_assigned_clip_then_completes(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    pid, auth, total = start(client, external_id="PID-1", study_id="S", session_id="X")
    assert total == 3
    seen = []
    for index in range(1, total + 1):
        r = client.get(f"/api/v1/participants/{pid}/next", headers=auth)
        assert r.status_code == 200, r.text
        nxt = r.json()
        assert (nxt["index"], nxt["total"], nxt["duration_s"]) == (index, 3, 2.0)
        assert nxt["video_url"] == f"/media/clips/{nxt['clip_id']}/video.mp4"
        status = client.get(f"/api/v1/participants/{pid}", headers=auth).json()
        assert (status["completed"], status["completion_code"], status["rated"]) == (
            False,
            None,
            index - 1,
        )
        r = client.post("/api/v1/responses", json=answer(pid, nxt["clip_id"]), headers=auth)
        assert r.status_code == 201, r.text
        seen.append(nxt["clip_id"])
    assert len(set(seen)) == 3 and set(seen) <= set(imported_clips)
    assert client.get(f"/api/v1/participants/{pid}/next", headers=auth).status_code == 204
    status = client.get(f"/api/v1/participants/{pid}", headers=auth).json()
    assert status["completed"] is True and status["rated"] == 3
    participant = db_session.get(Participant, pid)
    assert participant is not None
    assert status["completion_code"] == participant.completion_code
    assert (participant.external_id, participant.study_id, participant.session_id) == (
        "PID-1",
        "S",
        "X",
    )
    rows = db_session.scalars(select(Response).where(Response.participant_id == pid)).all()
    assert sorted(r.clip_id for r in rows) == sorted(seen)
    assert all(r.aggressive == 2 and r.timid == -3 and r.far == -2 for r in rows)
    assert all(r.created_at.tzinfo is not None for r in rows)


def test_response_same_body_twice_returns_same_id_and_stores_once(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    first = client.post("/api/v1/responses", json=answer(pid, clip), headers=auth)
    again = client.post("/api/v1/responses", json=answer(pid, clip), headers=auth)
    assert (first.status_code, again.status_code) == (201, 200)
    assert first.json() == again.json()
    n = db_session.scalar(select(func.count()).select_from(Response))
    assert n == 1


def test_response_different_body_for_rated_clip_is_409_and_keeps_first(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    first = client.post("/api/v1/responses", json=answer(pid, clip), headers=auth)
    changed = answer(pid, clip)
    changed["behavior"]["aggressive"] = -3
    r = client.post("/api/v1/responses", json=changed, headers=auth)
    assert r.status_code == 409
    assert str(first.json()["response_id"]) in r.json()["detail"]
    stored = db_session.scalars(select(Response)).one()
    assert stored.aggressive == 2


def test_response_for_unassigned_clip_is_403(client: TestClient, imported_clips: list[str]) -> None:
    pid, auth, _ = start(client)
    assigned = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    # 4 clips, 3 assigned: exactly one is not this participant's.
    statuses = {
        c: client.post("/api/v1/responses", json=answer(pid, c), headers=auth).status_code
        for c in imported_clips
    }
    assert statuses[assigned] == 201
    assert sorted(statuses.values()).count(403) == 1
    r = client.post("/api/v1/responses", json=answer(pid, "no-such-clip"), headers=auth)
    assert r.status_code == 403 and "no-such-clip" in r.json()["detail"]


def test_response_for_another_participant_is_403(
    client: TestClient, imported_clips: list[str]
) -> None:
    pid_a, auth_a, _ = start(client)
    pid_b, _, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid_a}/next", headers=auth_a).json()["clip_id"]
    r = client.post("/api/v1/responses", json=answer(pid_b, clip), headers=auth_a)
    assert r.status_code == 403
    assert client.get(f"/api/v1/participants/{pid_b}/next", headers=auth_a).status_code == 403


def _bad_bodies(pid: str, clip: str) -> list[tuple[str, dict[str, Any]]]:
    cases: list[tuple[str, dict[str, Any]]] = []
    for key in BEHAVIOR_KEYS:
        for value in (4, -4, 2.5, "2", None, True):
            body = answer(pid, clip)
            body["behavior"][key] = value
            cases.append((f"behavior.{key}", body))
        body = answer(pid, clip)
        del body["behavior"][key]
        cases.append((f"behavior.{key}", body))
    for key in ATTENTION_KEYS:
        for value in (3, -3, 1.5, "x"):
            body = answer(pid, clip)
            body["attention"][key] = value
            cases.append((f"attention.{key}", body))
        body = answer(pid, clip)
        del body["attention"][key]
        cases.append((f"attention.{key}", body))
    body = answer(pid, clip)
    body["behavior"]["angry"] = 1
    cases.append(("behavior.angry", body))
    body = answer(pid, clip)
    body["attention"]["behind"] = 1
    cases.append(("attention.behind", body))
    body = answer(pid, clip)
    body["rating"] = 1
    cases.append(("rating", body))
    for key in ("participant_id", "clip_id", "behavior", "attention", "watched_s"):
        body = answer(pid, clip)
        del body[key]
        cases.append((key, body))
    for value in (-1, "long", float("nan")):
        cases.append(("watched_s", answer(pid, clip, watched_s=value)))
    cases.append(("watched_s", answer(pid, clip, watched_s=0.5)))  # clip lasts 2 s
    return cases


def test_every_bad_field_is_422_naming_it(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    for field, body in _bad_bodies(pid, clip):
        if field == "watched_s" and body.get("watched_s") != body.get("watched_s"):
            r = client.post(
                "/api/v1/responses",
                content=_json_with_nan(body),
                headers=auth | {"Content-Type": "application/json"},
            )
        else:
            r = client.post("/api/v1/responses", json=body, headers=auth)
        assert r.status_code == 422, (field, r.text)
        fields = [d["field"] for d in r.json()["detail"]]
        assert field in fields, (field, fields)
    assert db_session.scalar(select(func.count()).select_from(Response)) == 0


def _json_with_nan(body: dict[str, Any]) -> str:
    import json

    return json.dumps(body)  # json.dumps writes NaN, which some clients send


def test_watched_s_one_second_short_is_accepted(
    client: TestClient, imported_clips: list[str]
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    r = client.post("/api/v1/responses", json=answer(pid, clip, watched_s=0.99), headers=auth)
    assert r.status_code == 422
    r = client.post("/api/v1/responses", json=answer(pid, clip, watched_s=1.0), headers=auth)
    assert r.status_code == 201


def test_participant_routes_need_their_token(client: TestClient, imported_clips: list[str]) -> None:
    pid, _, _ = start(client)
    assert client.get(f"/api/v1/participants/{pid}/next").status_code == 401
    bad = {"Authorization": f"Bearer {pid}.wrong"}
    assert client.get(f"/api/v1/participants/{pid}/next", headers=bad).status_code == 401
    assert client.post("/api/v1/responses", json=answer(pid, "clip-000")).status_code == 401


def test_participant_body_unknown_key_is_422(client: TestClient, imported_clips: list[str]) -> None:
    r = client.post("/api/v1/participants", json={"external_id": "a", "prolific": "b"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "prolific"


def test_participant_body_is_optional(client: TestClient, imported_clips: list[str]) -> None:
    r = client.post("/api/v1/participants")
    assert r.status_code == 201 and r.json()["clips_total"] == 3


def test_no_clips_is_503_with_hint(client: TestClient) -> None:
    r = client.post("/api/v1/participants", json={})
    assert r.status_code == 503 and "tdbm clips import" in r.json()["detail"]


def test_responses_are_append_only_in_the_database(
    client: TestClient, imported_clips: list[str], engine: Any
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    client.post("/api/v1/responses", json=answer(pid, clip), headers=auth)
    with pytest.raises(DBAPIError, match="append-only"), engine.begin() as conn:
        conn.execute(text("UPDATE responses SET aggressive = 0"))


def test_assignment_balances_clip_loads(
    client: TestClient,
    make_settings: Any,
    db_session: Session,
    import_clips: Any,
    write_manifest: Any,
    tmp_path: Any,
) -> None:
    # 7 clips, 3 per participant: after 7 participants every clip is held exactly 3 times,
    # counting assignments still in progress (no one has answered anything).
    import_clips(write_manifest(tmp_path / "seven", 7))
    for _ in range(7):
        start(client)
    loads = dict(
        db_session.execute(
            select(Assignment.clip_id, func.count()).group_by(Assignment.clip_id)
        ).all()
    )
    assert sorted(loads.values()) == [3] * 7
    per_participant = db_session.execute(
        select(Assignment.participant_id, func.count(func.distinct(Assignment.clip_id))).group_by(
            Assignment.participant_id
        )
    ).all()
    assert [n for _, n in per_participant] == [3] * 7


def test_assignment_prefers_least_rated_clips(
    make_settings: Any, db_session: Session, imported_clips: list[str]
) -> None:
    from app.services.loads import clip_loads
    from app.services.participants import create_participant

    settings = make_settings(clips_per_participant=2)
    first, _, _ = create_participant(db_session, settings, platform="api", seed=1)
    held = set(
        db_session.scalars(select(Assignment.clip_id).where(Assignment.participant_id == first.id))
    )
    second, _, _ = create_participant(db_session, settings, platform="api", seed=1)
    got = set(
        db_session.scalars(select(Assignment.clip_id).where(Assignment.participant_id == second.id))
    )
    assert got == set(imported_clips) - held
    assert sorted(clip_loads(db_session, settings).values()) == [1, 1, 1, 1]


def test_assignment_order_is_reproducible_from_the_seed(
    make_settings: Any, db_session: Session, imported_clips: list[str]
) -> None:
    from app.services.participants import create_participant

    settings = make_settings(clips_per_participant=4, assignment_hold_hours=1e-9)
    orders = []
    for seed in (7, 7, 8):
        p, _, _ = create_participant(db_session, settings, platform="api", seed=seed)
        orders.append(
            list(
                db_session.scalars(
                    select(Assignment.clip_id)
                    .where(Assignment.participant_id == p.id)
                    .order_by(Assignment.position)
                )
            )
        )
    assert orders[0] == orders[1]
    assert sorted(orders[2]) == sorted(orders[0]) == imported_clips


def test_a_row_stored_by_a_concurrent_winner_decides_the_answer(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    # As when an identical submission commits between this one's start and its INSERT: the
    # INSERT finds the pair taken (ON CONFLICT DO NOTHING) and the stored row decides.
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    body = answer(pid, clip)
    winner = Response(
        participant_id=pid,
        clip_id=clip,
        watched_s=body["watched_s"],
        **body["behavior"],
        **body["attention"],
    )
    db_session.add(winner)
    db_session.commit()
    again = client.post("/api/v1/responses", json=body, headers=auth)
    assert (again.status_code, again.json()) == (200, {"response_id": winner.id})
    changed = answer(pid, clip)
    changed["attention"]["far"] = 2
    conflict = client.post("/api/v1/responses", json=changed, headers=auth)
    assert conflict.status_code == 409 and str(winner.id) in conflict.json()["detail"]
    assert len(db_session.scalars(select(Response)).all()) == 1


def test_load_counters_follow_the_definition_through_every_kind_of_write(
    make_settings: Any, db_session: Session, imported_clips: list[str], client: TestClient
) -> None:
    import time

    from app.schemas.survey import ResponseIn
    from app.services.loads import clip_loads, current_loads, recount_loads
    from app.services.participants import create_participant
    from app.services.responses import submit_response

    settings = make_settings(clips_per_participant=3, assignment_hold_hours=0.5 / 3600)

    def check() -> None:
        db_session.expire_all()
        assert current_loads(db_session) == clip_loads(db_session, settings)

    people = [create_participant(db_session, settings, platform="api", seed=s) for s in (1, 2)]
    check()  # two starts: holds counted

    def rate(started: Any, n: int) -> None:
        clips = db_session.scalars(
            select(Assignment.clip_id)
            .where(Assignment.participant_id == started.participant.id)
            .order_by(Assignment.position)
        ).all()
        for clip in clips[:n]:
            body = ResponseIn.model_validate(answer(started.participant.id, clip))
            submit_response(db_session, body, participant_id=started.participant.id)

    rate(people[0], 1)
    check()  # a held assignment became a response
    time.sleep(0.6)  # both holds expire ...
    create_participant(db_session, settings, platform="api", seed=3)
    check()  # ... and the next start releases them
    released = db_session.scalars(
        select(Participant.hold_released_at).where(Participant.id == people[1].participant.id)
    ).one()
    assert released is not None
    rate(people[1], 3)  # a released participant comes back and finishes
    check()
    assert db_session.get(Participant, people[1].participant.id).completed_at is not None
    # A participant deleted by hand (withdrawal): the start-up recount repairs the counters.
    db_session.execute(
        text("DELETE FROM participants WHERE id = :p"), {"p": people[0].participant.id}
    )
    db_session.commit()
    assert current_loads(db_session) != clip_loads(db_session, settings)
    recount_loads(db_session, settings)
    check()
