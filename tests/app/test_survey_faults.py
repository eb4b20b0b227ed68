"""Durability under faults, checked against the database afterwards:

- ``kill -9`` of a live ``tdbm serve`` while clients submit responses, then a restart on the
  same port (SQLite and PostgreSQL);
- PostgreSQL terminating the app's connections every 0.25 s while clients start, fetch and
  submit (``pg_terminate_backend`` on the test's own database).

Clients behave as the participant's page does: a transport error or a 503 is retried with the
same body. Afterwards every acknowledged response is in the database exactly once with the
acknowledged id, a replay of every body returns 200 with that id, and a changed body gets 409.
During connection terminations no request may fail with a 500 or a broken connection.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from serveprocess import ServeProcess
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Assignment
from app.models import ResponseRow as Response
from tests.app.conftest import INSPECTOR
from tests.app.test_survey_api import answer

pytestmark = pytest.mark.slow

N_PARTICIPANTS = 24
CLIPS_EACH = 4
DEADLINE_S = 120.0


@pytest.fixture
def serve_process(db_url: str, engine: Any, tmp_path: Path) -> Iterator[ServeProcess]:
    server = ServeProcess(db_url, tmp_path, env={"TDBM_CLIPS_PER_PARTICIPANT": str(CLIPS_EACH)})
    try:
        yield server
    finally:
        server.stop()


class Clients:
    """Participants' pages: retry a transport error or a 503 with the same body."""

    def __init__(self, url: str) -> None:
        self.client = httpx.Client(
            base_url=url, timeout=30, limits=httpx.Limits(max_connections=32)
        )
        self.transport_errors = 0
        self.retried_503 = 0
        self.server_errors: list[str] = []
        self._lock = threading.Lock()

    def call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            try:
                r = self.client.request(method, path, **kwargs)
            except httpx.HTTPError:
                with self._lock:
                    self.transport_errors += 1
                time.sleep(0.1)
                continue
            if r.status_code == 503 and "retry-after" in r.headers:
                with self._lock:
                    self.retried_503 += 1
                time.sleep(0.1)
                continue
            if r.status_code >= 500:
                with self._lock:
                    self.server_errors.append(f"{method} {path}: {r.status_code} {r.text[:200]}")
            return r
        raise AssertionError(f"{method} {path}: no answer within {DEADLINE_S} s")

    def close(self) -> None:
        self.client.close()


def _participants(clients: Clients, n: int) -> list[tuple[str, dict[str, str]]]:
    out = []
    for i in range(n):
        r = clients.call("POST", "/api/v1/participants", json={"external_id": f"fault-{i}"})
        assert r.status_code == 201, r.text
        body = r.json()
        out.append((body["participant_id"], {"Authorization": f"Bearer {body['token']}"}))
    return out


def _jobs(
    db_session: Session, people: list[tuple[str, dict[str, str]]]
) -> list[tuple[dict[str, Any], dict[str, str]]]:
    jobs = []
    for pid, auth in people:
        clips = db_session.scalars(
            select(Assignment.clip_id).where(Assignment.participant_id == pid)
        ).all()
        assert len(clips) == CLIPS_EACH
        jobs += [(answer(pid, clip), auth) for clip in clips]
    return jobs


def _submit_all(
    clients: Clients,
    jobs: list[tuple[dict[str, Any], dict[str, str]]],
    on_ack: Callable[[int], None] = lambda n: None,
) -> dict[tuple[str, str], int]:
    acked: dict[tuple[str, str], int] = {}
    lock = threading.Lock()

    def submit(job: tuple[dict[str, Any], dict[str, str]]) -> None:
        body, auth = job
        r = clients.call("POST", "/api/v1/responses", json=body, headers=auth)
        assert r.status_code in (200, 201), r.text
        with lock:
            acked[(body["participant_id"], body["clip_id"])] = r.json()["response_id"]
            n = len(acked)
        on_ack(n)

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(submit, jobs))
    return acked


def _check_against_the_database(
    clients: Clients,
    db_session: Session,
    jobs: list[tuple[dict[str, Any], dict[str, str]]],
    acked: dict[tuple[str, str], int],
) -> None:
    db_session.expire_all()
    rows = db_session.execute(select(Response.participant_id, Response.clip_id, Response.id)).all()
    stored = {(pid, clip): rid for pid, clip, rid in rows}
    assert len(rows) == len(stored) == len(jobs)  # none duplicated
    assert acked == stored  # none lost, each with the id its client was given
    for body, auth in jobs:  # every retry of the same body: 200 and the same id
        r = clients.call("POST", "/api/v1/responses", json=body, headers=auth)
        assert (r.status_code, r.json()) == (
            200,
            {"response_id": acked[(body["participant_id"], body["clip_id"])]},
        )
    body, auth = jobs[0]
    changed = body | {"attention": body["attention"] | {"far": 2}}
    conflict = clients.call("POST", "/api/v1/responses", json=changed, headers=auth)
    assert conflict.status_code == 409


def test_kill_9_mid_load_loses_and_duplicates_nothing(
    serve_process: ServeProcess, imported_clips: list[str], db_session: Session
) -> None:
    serve_process.start()
    clients = Clients(serve_process.url)
    try:
        people = _participants(clients, N_PARTICIPANTS)
        jobs = _jobs(db_session, people)
        kills: list[int] = []
        kill_at = (len(jobs) // 4, len(jobs) // 2)
        restarted = threading.Event()

        def chaos() -> None:
            for target in kill_at:
                while len(acked_so_far) < target:
                    time.sleep(0.01)
                serve_process.kill()
                kills.append(len(acked_so_far))
                serve_process.start()
            restarted.set()

        acked_so_far: list[int] = []
        killer = threading.Thread(target=chaos)
        killer.start()
        acked = _submit_all(clients, jobs, on_ack=lambda n: acked_so_far.append(n))
        killer.join(DEADLINE_S)
        assert restarted.is_set() and len(kills) == 2
        assert kills[0] < len(jobs)  # the kills happened while submissions were in flight
        _check_against_the_database(clients, db_session, jobs, acked)
        assert clients.server_errors == []
    finally:
        clients.close()


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_terminated_postgres_connections_give_no_500_and_lose_nothing(
    live_server: Any,
    imported_clips: list[str],
    db_session: Session,
    db_url: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    import psycopg
    from sqlalchemy.engine import make_url

    server = live_server(clips_per_participant=CLIPS_EACH)
    clients = Clients(server.url)
    conninfo = make_url(db_url).set(drivername="postgresql").render_as_string(hide_password=False)
    stop = threading.Event()
    terminated = []

    def terminator() -> None:
        with psycopg.connect(conninfo, autocommit=True) as conn:
            while not stop.is_set():
                rows = conn.execute(
                    "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                    "WHERE datname = current_database() AND pid <> pg_backend_pid() "
                    "AND application_name <> %s",
                    (INSPECTOR,),
                ).fetchall()
                terminated.append(sum(1 for (ok,) in rows if ok))
                time.sleep(0.25)

    chaos = threading.Thread(target=terminator)
    try:
        chaos.start()
        people = _participants(clients, N_PARTICIPANTS)  # starts under fire too
        jobs = _jobs(db_session, people)
        nexts = []

        def walk(person: tuple[str, dict[str, str]]) -> None:
            pid, auth = person
            nexts.append(clients.call("GET", f"/api/v1/participants/{pid}/next", headers=auth))
            # The HTML page too (a sync route whose session closes after the response).
            cookie = {"Cookie": f"tdbm_participant={auth['Authorization'][7:]}"}
            nexts.append(clients.call("GET", "/survey/clip", headers=cookie))

        with ThreadPoolExecutor(8) as pool:
            list(pool.map(walk, people))
        acked = _submit_all(clients, jobs)
        stop.set()
        chaos.join(10)
        assert sum(terminated) > 10, terminated  # connections really were cut
        lost = [r for r in caplog.records if "database connection lost" in r.getMessage()]
        assert lost or clients.retried_503, "no request met a cut connection: a vacuous run"
        assert {r.status_code for r in nexts} == {200}
        assert clients.server_errors == []  # no 500, ever
        assert clients.transport_errors == 0  # no connection reset either
        _check_against_the_database(clients, db_session, jobs, acked)
    finally:
        stop.set()
        clients.close()
