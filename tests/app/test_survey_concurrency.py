"""50 participants at once against a real uvicorn server: nothing lost, nothing duplicated.

Every response is sent twice at the same moment (a double click, a platform retry), so the
unique constraint race is exercised too; both copies must get the same response_id. The starts
run under both assignment rules: balanced must stay balanced, and adaptive must equal the rule
replayed one start after the other (each start saw every hold before it).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from analysis.mapping.assignment import choose_adaptive, design_rows
from analysis.mapping.record import FitParams
from app.models import Assignment, Clip, Participant
from app.models import ResponseRow as Response
from app.services.assignment import adaptive_rule
from app.settings import Settings
from tests.app.test_survey_api import answer

N_PARTICIPANTS = 50
CLIPS_EACH = 3

pytestmark = pytest.mark.slow
MODES = pytest.mark.parametrize("mode", ["balanced", "adaptive"])


def check_assignment(session: Session, settings: Settings, mode: str) -> None:
    """Balanced: loads differ by at most one. Adaptive: every participant's clips are what the
    rule picks from their seed and the holds of everyone who started before them."""
    session.commit()
    people = session.execute(
        select(Participant.id, Participant.seed, Participant.assignment_mode).order_by(
            Participant.created_at
        )
    ).all()
    assert {m for _, _, m in people} == {mode}
    got = {
        pid: [c for c, _ in sorted(rows, key=lambda r: r[1])]
        for pid, rows in _group(
            session.execute(
                select(Assignment.participant_id, Assignment.clip_id, Assignment.position)
            ).all()
        ).items()
    }
    loads = Counter(c for clips in got.values() for c in clips)
    if mode == "balanced":
        assert max(loads.values()) - min(loads.values()) <= 1, loads
        return
    features = dict(session.execute(select(Clip.clip_id, Clip.features)).all())
    ids = sorted(features)
    keys = tuple(FitParams().behavior_features or ())
    design = design_rows(np.array([[features[c][k] for k in keys] for c in ids], dtype=float), keys)
    held = np.zeros(len(ids))
    for pid, seed, _ in people:
        picked = choose_adaptive(
            design,
            held,
            settings.clips_per_participant,
            adaptive_rule(settings),
            np.random.default_rng(seed),
        )
        assert got[pid] == [ids[i] for i in picked], pid
        held[picked] += 1


def _group(rows: list[Any]) -> dict[str, list[tuple[str, int]]]:
    out: dict[str, list[tuple[str, int]]] = {}
    for pid, clip, position in rows:
        out.setdefault(pid, []).append((clip, position))
    return out


@MODES
def test_fifty_participants_submitting_at_once_lose_nothing(
    live_server: Any, imported_clips: list[str], db_session: Session, mode: str
) -> None:
    server = live_server(clips_per_participant=CLIPS_EACH, assignment=mode)
    limits = httpx.Limits(max_connections=2 * N_PARTICIPANTS)
    with httpx.Client(base_url=server.url, timeout=120.0, limits=limits) as client:
        start = threading.Barrier(N_PARTICIPANTS)

        def create(i: int) -> dict[str, Any]:
            start.wait()
            r = client.post("/api/v1/participants", json={"external_id": f"load-{i}"})
            assert r.status_code == 201, r.text
            return r.json()

        with ThreadPoolExecutor(N_PARTICIPANTS) as pool:
            people = list(pool.map(create, range(N_PARTICIPANTS)))
        check_assignment(db_session, server.settings, mode)

        # Every participant's clips, read from their own /next sequence is not possible
        # without answering, so take the assignment from the database.
        jobs = []
        for person in people:
            pid = person["participant_id"]
            auth = {"Authorization": f"Bearer {person['token']}"}
            clips = db_session.scalars(
                select(Assignment.clip_id).where(Assignment.participant_id == pid)
            ).all()
            for clip in clips:
                body = answer(pid, clip)
                jobs += [(body, auth), (body, auth)]  # the same body twice, back to back
        go = threading.Barrier(2 * N_PARTICIPANTS)

        def submit(job: tuple[dict[str, Any], dict[str, str]]) -> tuple[str, str, int, int]:
            body, auth = job
            with contextlib.suppress(threading.BrokenBarrierError):
                go.wait(timeout=30)  # a broken barrier (a slow batch) just fires at once
            r = client.post("/api/v1/responses", json=body, headers=auth)
            assert r.status_code in (200, 201), r.text
            return body["participant_id"], body["clip_id"], r.status_code, r.json()["response_id"]

        with ThreadPoolExecutor(2 * N_PARTICIPANTS) as pool:
            results = list(pool.map(submit, jobs))

    assert len(results) == 2 * N_PARTICIPANTS * CLIPS_EACH
    by_pair: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for pid, clip, code, rid in results:
        by_pair.setdefault((pid, clip), []).append((code, rid))
    for pair, answers in by_pair.items():
        codes = sorted(code for code, _ in answers)
        assert codes == [200, 201], (pair, answers)  # exactly one insert, one replay
        assert len({rid for _, rid in answers}) == 1, (pair, answers)

    rows = db_session.execute(select(Response.participant_id, Response.clip_id)).all()
    assert len(rows) == N_PARTICIPANTS * CLIPS_EACH
    assert set(map(tuple, rows)) == set(by_pair)
    completed = db_session.scalar(
        select(func.count()).select_from(Participant).where(Participant.completed_at.is_not(None))
    )
    assert completed == N_PARTICIPANTS


@MODES
def test_two_hundred_arrivals_at_once_wait_briefly_and_all_start(
    live_server: Any, imported_clips: list[str], db_session: Session, mode: str
) -> None:
    # Fewer slots (4) than the thread pool has threads (40): before the load hardening a pool
    # smaller than the thread pool deadlocked here until the 30 s pool timeout gave 500s.
    # All 200 arrive from 127.0.0.1 here: the per-address creation limit is lifted.
    server = live_server(
        clips_per_participant=CLIPS_EACH,
        max_concurrent_requests=4,
        assignment=mode,
        create_limit="100000/minute",
    )
    n = 200
    start = threading.Barrier(n)
    statuses: list[int] = []
    lock = threading.Lock()
    limits = httpx.Limits(max_connections=n)
    with httpx.Client(base_url=server.url, timeout=120.0, limits=limits) as client:

        def arrive(i: int) -> str:
            start.wait()
            while True:
                r = client.post("/api/v1/participants", json={"external_id": f"burst-{i}"})
                with lock:
                    statuses.append(r.status_code)
                if r.status_code == 503 and "retry-after" in r.headers:
                    time.sleep(float(r.headers["retry-after"]))
                    continue
                assert r.status_code == 201, r.text
                return r.json()["participant_id"]

        with ThreadPoolExecutor(n) as pool:
            ids = list(pool.map(arrive, range(n)))
    assert len(set(ids)) == n and set(statuses) <= {201, 503}
    assert db_session.scalar(select(func.count()).select_from(Participant)) == n
    check_assignment(db_session, server.settings, mode)


def test_overload_is_a_503_with_retry_after_not_an_error(
    live_server: Any, imported_clips: list[str], monkeypatch: Any
) -> None:
    from app.services import participants as survey

    real = survey.next_clip

    def slow(*args: Any) -> Any:
        time.sleep(0.6)  # a handler that holds its slot for a while
        return real(*args)

    monkeypatch.setattr(survey, "next_clip", slow)
    for queued, timeout in ((0, 10.0), (10, 0.2)):  # queue full; waited too long
        server = live_server(
            max_concurrent_requests=1,
            max_queued_requests=queued,
            queue_timeout_s=timeout,
            retry_after_s=3,
        )
        with httpx.Client(base_url=server.url, timeout=30.0) as client:
            created = client.post("/api/v1/participants", json={}).json()
            url = f"/api/v1/participants/{created['participant_id']}/next"
            auth = {"Authorization": f"Bearer {created['token']}"}
            with ThreadPoolExecutor(4) as pool:
                replies = list(
                    pool.map(lambda _, u=url, a=auth: client.get(u, headers=a), range(4))
                )
        codes = sorted(r.status_code for r in replies)
        assert codes[0] == 200 and 503 in codes and set(codes) <= {200, 503}, codes
        for r in replies:
            if r.status_code == 503:
                assert r.headers["retry-after"] == "3" and "retry in 3 s" in r.json()["detail"]
