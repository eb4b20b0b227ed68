"""One platform id is one participant: an id that has started resumes (with its attempt id) or
gets 409, in every spelling the normalisation rule folds together (app.text)."""

from __future__ import annotations

import threading
from typing import Any

import httpx
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Participant

PID = "5f3e1c2b9a8d7e6f5a4b3c2d"
#: The same Prolific id as a participant's browser or a copy-and-paste may bring it.
VARIANTS = [
    f"  {PID} ",
    PID.upper(),
    "５" + PID[1:],  # a full-width digit
    PID[:4] + "\u200b" + PID[4:] + "\ufeff",  # zero-width space and BOM
]


def _participants(db_session: Session) -> list[Participant]:
    db_session.expire_all()
    return list(db_session.scalars(select(Participant)))


def test_an_external_id_that_has_started_resumes_or_is_409(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    first = client.post("/api/v1/participants", json={"external_id": PID, "session_id": "s1"})
    assert first.status_code == 201
    old = {"Authorization": f"Bearer {first.json()['token']}"}
    pid = first.json()["participant_id"]
    for variant in VARIANTS:
        again = client.post(
            "/api/v1/participants", json={"external_id": variant, "session_id": "s1"}
        )
        assert again.status_code == 200, again.text
        assert again.json()["participant_id"] == pid and again.json()["clips_total"] == 3
        new = {"Authorization": f"Bearer {again.json()['token']}"}
        assert client.get(f"/api/v1/participants/{pid}", headers=new).status_code == 200
        assert client.get(f"/api/v1/participants/{pid}", headers=old).status_code == 401
        old = new
        for body in ({"external_id": variant}, {"external_id": variant, "session_id": "s2"}):
            refused = client.post("/api/v1/participants", json=body)
            assert refused.status_code == 409 and "already started" in refused.json()["detail"]
    (only,) = _participants(db_session)
    assert only.external_id == PID


def test_mturk_worker_ids_fold_case(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    body = {"worker_id": "a1b2c3d4e5f6g7", "assignment_id": "A1"}
    assert client.post("/api/v1/participants", json=body).status_code == 201
    assert (
        client.post("/api/v1/participants", json={"worker_id": " A1B2C3D4E5F6G7"}).status_code
        == 409
    )
    (only,) = _participants(db_session)
    assert only.worker_id == "A1B2C3D4E5F6G7"


def test_simultaneous_starts_of_one_id_make_one_participant(
    live_server: Any, imported_clips: list[str], db_session: Session
) -> None:
    server = live_server()
    statuses: list[int] = []
    barrier = threading.Barrier(12)

    def arrive(i: int) -> None:
        body = {"external_id": VARIANTS[i % len(VARIANTS)], "session_id": "s1"}
        with httpx.Client(base_url=server.url, timeout=30) as c:
            barrier.wait()
            statuses.append(c.post("/api/v1/participants", json=body).status_code)

    threads = [threading.Thread(target=arrive, args=(i,)) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert statuses.count(201) == 1 and set(statuses) <= {200, 201, 409}, statuses
    assert len(_participants(db_session)) == 1
