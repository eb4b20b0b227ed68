"""The three per-client limits (app.security): admin failures, participant-token failures and
creations, kept apart so that one bad client behind a shared address blocks no honest
participant; and the early release of holds nobody uses."""

from __future__ import annotations

import secrets
import time
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.main import create_app
from app.models import Participant
from tests.app.test_survey_api import answer

SITE = "https://testserver"
#: One campus NAT: every participant and the bad client share this address.
NAT = "203.0.113.50"


def _start(c: TestClient) -> tuple[str, dict[str, str]]:
    r = c.post("/api/v1/participants", json={})
    assert r.status_code == 201, r.text
    return r.json()["participant_id"], {"Authorization": f"Bearer {r.json()['token']}"}


def test_fifty_honest_participants_behind_one_address_outlast_one_bad_client(
    make_settings: Any, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    app = create_app(make_settings(clips_per_participant=2))
    with TestClient(app, base_url=SITE, client=(NAT, 1)) as c:
        honest = [_start(c) for _ in range(50)]
        victim_id = honest[0][0]
        # The bad client, same address: wrong tokens for made-up ids and for one real id,
        # wrong admin tokens, and the admin token sent to participant routes.
        for _ in range(30):
            guess = {"Authorization": f"Bearer {secrets.token_hex(12)}.{secrets.token_hex(8)}"}
            made_up = c.get(f"/api/v1/participants/{victim_id}/next", headers=guess)
            assert made_up.status_code in (401, 403)
            assert c.get("/api/v1/clips", headers={"Authorization": "Bearer no"}).status_code in (
                401,
                429,
            )
            admin_there = c.get(f"/api/v1/participants/{victim_id}/next", headers=admin_headers)
            assert admin_there.status_code == 401
        assert c.get("/api/v1/clips", headers=admin_headers).status_code == 429  # admin: blocked
        # Every honest participant goes through the whole survey, none sees a 429.
        for pid, auth in honest:
            while (
                nxt := c.get(f"/api/v1/participants/{pid}/next", headers=auth)
            ).status_code == 200:
                r = c.post(
                    "/api/v1/responses", json=answer(pid, nxt.json()["clip_id"]), headers=auth
                )
                assert r.status_code == 201, r.text
            assert nxt.status_code == 204
            assert c.get(f"/api/v1/participants/{pid}", headers=auth).json()["completed"]


def test_participant_token_failures_block_only_the_id_they_name(
    make_settings: Any, imported_clips: list[str]
) -> None:
    app = create_app(make_settings(participant_failures_limit="3/minute"))
    with TestClient(app, base_url=SITE, client=(NAT, 1)) as c:
        pid, auth = _start(c)
        other, other_auth = _start(c)
        wrong = {"Authorization": f"Bearer {pid}.not-the-secret"}
        statuses = [
            c.get(f"/api/v1/participants/{pid}", headers=wrong).status_code for _ in range(4)
        ]
        assert statuses == [401, 401, 401, 429]
        blocked = c.get(f"/api/v1/participants/{pid}", headers=auth)  # even the right token
        assert blocked.status_code == 429 and 1 <= int(blocked.headers["retry-after"]) <= 60
        assert c.get(f"/api/v1/participants/{other}", headers=other_auth).status_code == 200
    with TestClient(app, base_url=SITE, client=("198.51.100.1", 1)) as elsewhere:
        assert elsewhere.get(f"/api/v1/participants/{pid}", headers=auth).status_code == 200


def test_creations_are_limited_per_address(
    make_settings: Any, imported_clips: list[str], db_session: Session
) -> None:
    app = create_app(make_settings(create_limit="4/minute"))
    with TestClient(app, base_url=SITE, client=(NAT, 1)) as c:
        assert [c.post("/api/v1/participants", json={}).status_code for _ in range(5)] == [
            201
        ] * 4 + [429]
        page = c.post("/survey/consent", data={"consent": "yes"})
        assert page.status_code == 429 and 1 <= int(page.headers["retry-after"]) <= 60
        assert "Too many people are starting" in page.text
    with TestClient(app, base_url=SITE, client=("198.51.100.1", 1)) as elsewhere:
        assert elsewhere.post("/api/v1/participants", json={}).status_code == 201
    assert len(db_session.scalars(select(Participant.id)).all()) == 5


def test_holds_of_participants_who_never_answer_are_released_early(
    make_settings: Any, db_session: Session, imported_clips: list[str]
) -> None:
    from app.schemas.survey import ResponseIn
    from app.services.loads import clip_loads, current_loads
    from app.services.participants import create_participant, next_clip
    from app.services.responses import submit_response

    # Holds last 2 h, but 0.5 s for a participant who has answered nothing by then.
    settings = make_settings(clips_per_participant=2, assignment_unanswered_minutes=0.5 / 60)
    idle = create_participant(db_session, settings, platform="api", seed=1).participant
    busy = create_participant(db_session, settings, platform="api", seed=2).participant
    found = next_clip(db_session, busy)
    assert found is not None
    body = ResponseIn.model_validate(answer(busy.id, found.clip.clip_id))
    submit_response(db_session, body, participant_id=busy.id)
    assert sum(current_loads(db_session).values()) == 4  # 3 holds + 1 response
    time.sleep(0.6)
    create_participant(db_session, settings, platform="api", seed=3)
    db_session.expire_all()
    released = dict(db_session.execute(select(Participant.id, Participant.hold_released_at)).all())
    assert released[idle.id] is not None and released[busy.id] is None
    # idle's 2 holds are gone; busy's 1 hold + 1 response and the newcomer's 2 holds remain.
    assert sum(current_loads(db_session).values()) == 4
    assert current_loads(db_session) == clip_loads(db_session, settings)
    # The idle participant can still answer, and the answer counts.
    found = next_clip(db_session, idle)
    assert found is not None
    body = ResponseIn.model_validate(answer(idle.id, found.clip.clip_id))
    submit_response(db_session, body, participant_id=idle.id)
    db_session.expire_all()
    assert sum(current_loads(db_session).values()) == 5
    assert current_loads(db_session) == clip_loads(db_session, settings)
