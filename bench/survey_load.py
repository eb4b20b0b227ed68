"""The survey under load, measured from outside as a new user would: a real ``tdbm serve``
subprocess on a free loopback port, driven by httpx/asyncio clients in this process.

    .venv/bin/python bench/survey_load.py                       # SQLite, PostgreSQL, PostgreSQL ×2
    .venv/bin/python bench/survey_load.py --backends sqlite --concurrency 50 --seconds 5
    .venv/bin/python bench/survey_load.py --sql                 # statements per request (no HTTP)
    .venv/bin/python bench/survey_load.py --py-spy /tmp/prof    # flame graphs of the server
    git archive 2481ad7 | tar -x -C /tmp/before     # the code before the load hardening ...
    .venv/bin/python bench/survey_load.py --pythonpath /tmp/before   # ... measured the same way

Every run measures its own **ceiling** first: the same server's no-op route (``/healthz``, or
``/openapi.json`` on a build without it) hammered by the same clients, so the survey figures
can be read as a fraction of what this machine, this client and this server can do at all
(the client shares the two cores with the server). Then, per backend and concurrency:

``create``     clients create participants back to back (consent → participant + assignment)
``respond``    clients post the 10 responses of the participants created so far, one
               participant at a time as a page would (assignments read from the database)
``flow``       clients run the whole participant flow: create, then 10 × (``/next``, response)
``burst``      ``--burst`` participants arrive spread over one second (open loop), each then
               submits its 10 responses; afterwards every acknowledged response is checked
               against the database: stored exactly once, with the acknowledged id
``launch``     ``--launch N`` (600 for a study's opening minute): N participants arrive as a
               Poisson process over ``--launch-seconds`` (60), each then answers its 10 clips
               with a think time drawn uniformly from 2–4 s before each clip (open loop, as
               a real launch); latency per request kind (p50, p95, p99, max) and the same
               stored-once check as the burst

An *error* is a transport failure, a 5xx other than 503-with-``Retry-After``, or any status the
API does not document for that request. A 503 with ``Retry-After`` is honoured (the client
waits and retries, as the participant's page does) and counted apart. Targets (set when the
survey was hardened for load): 0 errors in the burst with every response stored once;
``respond`` ≥ 50% of the ceiling at 50 clients; p99 < 250 ms at 50 clients. Figures are
printed, never asserted; the load average is printed beside them because other jobs may share
the machine.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS  # noqa: E402

TDBM = Path(sys.executable).with_name("tdbm")
N_CLIPS = 200
CLIPS_EACH = 10
CLIP_SECONDS = 2.0
ADMIN_TOKEN = secrets.token_urlsafe(32)
DEFAULT_POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"

#: Statuses each request may answer without being an error (DESIGN §10).
EXPECTED = {
    "create": {201},
    "next": {200, 204},
    "respond": {200, 201},
    "ceiling": {200},
}


# --------------------------------------------------------------------------- the database


def prepare_database(
    backend: str, workdir: Path, postgres_url: str, pythonpath: Path | None = None
) -> tuple[str, Callable[[], None]]:
    """A database with :data:`N_CLIPS` clips, migrated and filled by the served code's own
    ``tdbm db upgrade`` and ``tdbm clips import``; returns its URL and a cleanup."""
    if backend == "sqlite":
        url = f"sqlite:///{workdir / 'bench.db'}"

        def drop() -> None:
            pass
    else:
        import psycopg
        from sqlalchemy.engine import make_url

        server = make_url(postgres_url)
        name = f"tdbm_bench_{secrets.token_hex(5)}"
        conninfo = server.set(drivername="postgresql").render_as_string(hide_password=False)
        with psycopg.connect(conninfo, autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        url = server.set(database=name).render_as_string(hide_password=False)

        def drop() -> None:
            with psycopg.connect(conninfo, autocommit=True) as conn:
                conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    manifest = write_manifest(workdir / "clips")
    env = server_env(url, pythonpath)
    for args in (["db", "upgrade"], ["clips", "import", str(manifest)]):
        subprocess.run([str(TDBM), *args], env=env, check=True, capture_output=True)
    return url, drop


def server_env(database_url: str, pythonpath: Path | None) -> dict[str, str]:
    """The environment of the served code: its database, token and, with ``--pythonpath``,
    another checkout of the code (to measure a revision before a change on the same machine)."""
    env = os.environ | {
        "TDBM_DATABASE_URL": database_url,
        "TDBM_ADMIN_TOKEN": ADMIN_TOKEN,
        "TDBM_CLIPS_PER_PARTICIPANT": str(CLIPS_EACH),
        "TDBM_SECURE_COOKIES": "0",
        # Every virtual client is 127.0.0.1: the per-address creation limit is for strangers.
        "TDBM_CREATE_LIMIT": "10000000/minute",
    }
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return env


def write_manifest(folder: Path) -> Path:
    """A renderer-style manifest of placeholder clips (the load never fetches the videos)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    clips = []
    for i in range(N_CLIPS):
        clip_id = f"bench-{i:04d}"
        (folder / f"{clip_id}.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(64))
        clips.append(
            {
                "clip_id": clip_id,
                "video": f"{clip_id}.mp4",
                "source": "bench",
                "vehicle_id": i,
                "start_frame": 0,
                "end_frame": 59,
                "fps": 30,
                "width": 160,
                "height": 90,
                "duration_s": CLIP_SECONDS,
                "features": {
                    k: float(v) for k, v in zip(FEATURE_KEYS, rng.normal(size=10), strict=True)
                },
            }
        )
    path = folder / "manifest.json"
    path.write_text(
        json.dumps(
            {
                "schema_version": 1,
                "created_at": "2026-01-01T00:00:00+00:00",
                "renderer": {"version": "bench"},
                "clips": clips,
            }
        )
    )
    return path


def assignments_of(url: str, participant_ids: list[str]) -> dict[str, list[str]]:
    """Each participant's clips in page order, read from the database."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from app.db import make_engine
    from app.models import Assignment

    engine = make_engine(url)
    out: dict[str, list[str]] = defaultdict(list)
    try:
        with Session(engine) as session:
            for start in range(0, len(participant_ids), 500):
                chunk = participant_ids[start : start + 500]
                rows = session.execute(
                    select(Assignment.participant_id, Assignment.clip_id)
                    .where(Assignment.participant_id.in_(chunk))
                    .order_by(Assignment.participant_id, Assignment.position)
                )
                for pid, clip in rows:
                    out[pid].append(clip)
    finally:
        engine.dispose()
    return out


def stored_responses(url: str, participant_ids: list[str]) -> dict[tuple[str, str], list[int]]:
    """(participant, clip) → ids of the stored rows, for the given participants."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from app.db import make_engine
    from app.models import ResponseRow as Response

    engine = make_engine(url)
    out: dict[tuple[str, str], list[int]] = defaultdict(list)
    try:
        with Session(engine) as session:
            for start in range(0, len(participant_ids), 500):
                chunk = participant_ids[start : start + 500]
                rows = session.execute(
                    select(Response.participant_id, Response.clip_id, Response.id).where(
                        Response.participant_id.in_(chunk)
                    )
                )
                for pid, clip, rid in rows:
                    out[(pid, clip)].append(rid)
    finally:
        engine.dispose()
    return out


# --------------------------------------------------------------------------- the server


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    url: str
    process: subprocess.Popen[bytes]
    log: Path

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)


def start_server(
    database_url: str, workdir: Path, workers: int, pythonpath: Path | None = None
) -> Server:
    port = free_port()
    env = server_env(database_url, pythonpath)
    log = workdir / f"server-{port}.log"
    args = [str(TDBM), "serve", "--host", "127.0.0.1", "--port", str(port)]
    if workers > 1:
        args += ["--workers", str(workers)]
    with log.open("wb") as out:
        process = subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT)
    server = Server(f"http://127.0.0.1:{port}", process, log)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"tdbm serve exited:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(f"{server.url}/openapi.json", timeout=2).status_code == 200:
                return server
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    server.stop()
    raise RuntimeError(f"tdbm serve did not answer within 120 s:\n{log.read_text()[-3000:]}")


# --------------------------------------------------------------------------- the clients


class TransportError(Exception):
    """The connection broke (reset, closed mid-answer) or the answer did not come in time."""


@dataclass
class Reply:
    status_code: int
    headers: dict[str, str]
    content: bytes

    def json(self) -> Any:
        return json.loads(self.content)

    @property
    def text(self) -> str:
        return self.content.decode(errors="replace")


class LoopbackClient:
    """One keep-alive HTTP/1.1 connection to the server under test, like a participant's tab.

    Why not httpx for the load: with 50 requests in flight on one ``AsyncClient`` it spends
    4.6 ms of CPU per request (1.0 ms with one client per task) against the server's ~1.3 ms
    for a response, so on two shared cores it measured mostly itself; this client spends
    0.05 ms (measured against ``/healthz`` in one run). It speaks only what this server sends:
    ``Content-Length`` or chunked bodies.
    """

    def __init__(self, url: str, timeout_s: float = 60.0) -> None:
        host, _, port = url.removeprefix("http://").partition(":")
        self.host, self.port, self.timeout_s = host, int(port), timeout_s
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def request(
        self,
        method: str,
        path: str,
        *,
        json: Any = None,
        headers: dict[str, str] | None = None,
    ) -> Reply:
        body = b"" if json is None else _json_bytes(json)
        lines = [f"{method} {path} HTTP/1.1", f"Host: {self.host}:{self.port}"]
        lines.append(f"Content-Length: {len(body)}")
        if json is not None:
            lines.append("Content-Type: application/json")
        lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
        data = ("\r\n".join(lines) + "\r\n\r\n").encode() + body
        try:
            if self._writer is None:
                self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
            self._writer.write(data)
            reply = await asyncio.wait_for(self._read(), self.timeout_s)
        except (
            OSError,
            asyncio.IncompleteReadError,
            asyncio.LimitOverrunError,
            TimeoutError,
        ) as exc:
            await self.close()
            raise TransportError(f"{type(exc).__name__}: {exc}") from None
        if reply.headers.get("connection", "").lower() == "close":
            await self.close()
        return reply

    async def _read(self) -> Reply:
        assert self._reader is not None
        head = await self._reader.readuntil(b"\r\n\r\n")
        status_line, *header_lines = head.decode("latin-1").split("\r\n")
        status = int(status_line.split(" ", 2)[1])
        headers = {}
        for line in header_lines:
            if line:
                name, _, value = line.partition(":")
                headers[name.strip().lower()] = value.strip()
        if "content-length" in headers:
            content = await self._reader.readexactly(int(headers["content-length"]))
        elif headers.get("transfer-encoding", "").lower() == "chunked":
            parts = []
            while size := int((await self._reader.readuntil(b"\r\n")).strip(), 16):
                parts.append(await self._reader.readexactly(size))
                await self._reader.readexactly(2)
            await self._reader.readuntil(b"\r\n")
            content = b"".join(parts)
        else:
            content = b""
        return Reply(status, headers, content)

    async def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(OSError):
                await self._writer.wait_closed()
        self._reader = self._writer = None


def _json_bytes(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":")).encode()


class HttpxClient:
    """The same interface over one ``httpx.AsyncClient`` shared by every virtual client: the
    load generator the first load measurements used, kept to reproduce their figures
    (``--client httpx``)."""

    def __init__(self, shared: httpx.AsyncClient) -> None:
        self._shared = shared

    async def request(
        self, method: str, path: str, *, json: Any = None, headers: dict[str, str] | None = None
    ) -> Reply:
        try:
            r = await self._shared.request(method, path, json=json, headers=headers)
        except httpx.HTTPError as exc:
            raise TransportError(f"{type(exc).__name__}: {exc}") from None
        return Reply(r.status_code, dict(r.headers), r.content)

    async def close(self) -> None:
        pass


@contextlib.asynccontextmanager
async def virtual_clients(url: str, n: int, kind: str) -> AsyncIterator[list[Any]]:
    """``n`` clients: a connection each (``raw``), or one shared httpx pool (``httpx``)."""
    if kind == "raw":
        clients: list[Any] = [LoopbackClient(url) for _ in range(n)]
        try:
            yield clients
        finally:
            for c in clients:
                await c.close()
        return
    async with http_client(url, n) as shared:
        yield [HttpxClient(shared)] * n


@dataclass
class Tally:
    """Latencies [s] per request kind, errors with a sample of their reasons, 503 retries."""

    latency: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    errors: int = 0
    reasons: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    retried_503: int = 0

    def p(self, kind: str, q: float) -> float:
        values = self.latency.get(kind)
        return float(np.percentile(values, q)) if values else float("nan")

    def count(self, kind: str) -> int:
        return len(self.latency.get(kind, ()))

    def error(self, reason: str) -> None:
        self.errors += 1
        self.reasons[reason[:160]] += 1


async def call(
    client: Any,
    tally: Tally,
    kind: str,
    method: str,
    url: str,
    *,
    retries: int = 5,
    **kwargs: Any,
) -> Reply | None:
    """One request; 503 + Retry-After and transport errors are retried (the body is the same,
    and every survey write is idempotent or safe to repeat). Latency counts from the first try."""
    t0 = time.perf_counter()
    for attempt in range(retries + 1):
        try:
            r = await client.request(method, url, **kwargs)
        except TransportError as exc:
            if attempt == retries:
                tally.error(f"{kind}: {exc}")
                return None
            tally.error(f"{kind}: {str(exc).partition(':')[0]} (retried)")
            await asyncio.sleep(0.2)
            continue
        if r.status_code == 503 and "retry-after" in r.headers and attempt < retries:
            tally.retried_503 += 1
            await asyncio.sleep(min(float(r.headers["retry-after"]), 5.0))
            continue
        if r.status_code not in EXPECTED[kind]:
            tally.error(f"{kind}: {r.status_code} {r.text[:100]}")
            return None
        tally.latency[kind].append(time.perf_counter() - t0)
        return r
    return None


def response_body(participant_id: str, clip_id: str, rng: np.random.Generator) -> dict[str, Any]:
    return {
        "participant_id": participant_id,
        "clip_id": clip_id,
        "behavior": {k: int(v) for k, v in zip(BEHAVIOR_KEYS, rng.integers(-3, 4, 6), strict=True)},
        "attention": {
            k: int(v) for k, v in zip(ATTENTION_KEYS, rng.integers(-2, 3, 4), strict=True)
        },
        "watched_s": CLIP_SECONDS,
    }


@dataclass
class Person:
    participant_id: str
    token: str
    clips: list[str] = field(default_factory=list)
    acknowledged: dict[str, int] = field(default_factory=dict)

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


async def create(client: Any, tally: Tally, external_id: str) -> Person | None:
    r = await call(
        client, tally, "create", "POST", "/api/v1/participants", json={"external_id": external_id}
    )
    if r is None:
        return None
    body = r.json()
    return Person(body["participant_id"], body["token"])


async def respond(
    client: Any, tally: Tally, person: Person, clip: str, rng: np.random.Generator
) -> None:
    r = await call(
        client,
        tally,
        "respond",
        "POST",
        "/api/v1/responses",
        json=response_body(person.participant_id, clip, rng),
        headers=person.auth,
    )
    if r is not None:
        person.acknowledged[clip] = r.json()["response_id"]


async def take_survey(
    client: Any, tally: Tally, external_id: str, rng: np.random.Generator
) -> Person | None:
    """What a participant's pages do: create, then next/respond until 204."""
    person = await create(client, tally, external_id)
    if person is None:
        return None
    for _ in range(CLIPS_EACH + 1):
        r = await call(
            client,
            tally,
            "next",
            "GET",
            f"/api/v1/participants/{person.participant_id}/next",
            headers=person.auth,
        )
        if r is None or r.status_code == 204:
            break
        clip = r.json()["clip_id"]
        person.clips.append(clip)
        await respond(client, tally, person, clip, rng)
    return person


async def closed_loop(
    n_clients: int, seconds: float, job: Callable[[int], Awaitable[bool]]
) -> float:
    """``n_clients`` each run ``job`` back to back until ``seconds`` pass or it returns False;
    returns the wall time [s]."""
    deadline = time.perf_counter() + seconds
    t0 = time.perf_counter()

    async def client_loop(i: int) -> None:
        while time.perf_counter() < deadline:
            if not await job(i):
                return

    await asyncio.gather(*(client_loop(i) for i in range(n_clients)))
    return time.perf_counter() - t0


def http_client(url: str, n: int) -> httpx.AsyncClient:
    # Idle connections are dropped after 2 s, long before the server's keep-alive timeout
    # (app.server.KEEP_ALIVE_S): a request sent on a connection the server is closing is lost.
    limits = httpx.Limits(
        max_connections=n + 20, max_keepalive_connections=n + 20, keepalive_expiry=2.0
    )
    return httpx.AsyncClient(base_url=url, limits=limits, timeout=httpx.Timeout(60.0))


# --------------------------------------------------------------------------- the phases


@dataclass
class Row:
    backend: str
    clients: int
    ceiling: float
    created_per_s: float
    create_p99: float
    responses_per_s: float
    respond_p50: float
    respond_p99: float
    flow_responses_per_s: float
    flow_p99: float
    errors: int
    retried: int
    load: str


async def ceiling_rate(
    url: str, path: str, n: int, seconds: float, kind: str
) -> tuple[float, Tally]:
    tally = Tally()
    async with virtual_clients(url, n, kind) as clients:

        async def job(i: int) -> bool:
            await call(clients[i], tally, "ceiling", "GET", path, retries=0)
            return True

        wall = await closed_loop(n, seconds, job)
    return tally.count("ceiling") / wall, tally


async def measure(
    backend: str,
    url: str,
    db_url: str,
    n: int,
    seconds: float,
    ceiling: float,
    run: str,
    kind: str,
) -> Row:
    load0 = os.getloadavg()[0]
    tally = Tally()
    people: list[Person] = []
    async with virtual_clients(url, n, kind) as clients:

        async def create_job(i: int) -> bool:
            person = await create(clients[i], tally, f"{run}-c{n}-{i}-{len(people)}")
            if person is not None:
                people.append(person)
            return True

        create_wall = await closed_loop(n, seconds, create_job)
        created = tally.count("create")
        create_p99 = tally.p("create", 99)

        clips = assignments_of(db_url, [p.participant_id for p in people])
        queue = list(people)
        rngs = [np.random.default_rng([7, i]) for i in range(n)]

        async def respond_job(i: int) -> bool:
            if not queue:
                return False
            person = queue.pop()
            for clip in clips[person.participant_id]:
                await respond(clients[i], tally, person, clip, rngs[i])
            return True

        respond_wall = await closed_loop(n, seconds, respond_job)
        responded = tally.count("respond")
        respond_p50, respond_p99 = tally.p("respond", 50), tally.p("respond", 99)

        flow = Tally()

        async def flow_job(i: int) -> bool:
            await take_survey(clients[i], flow, f"{run}-f{n}-{i}-{secrets.token_hex(4)}", rngs[i])
            return True

        flow_wall = await closed_loop(n, seconds, flow_job)
    all_latency = [x for values in flow.latency.values() for x in values]
    load1 = os.getloadavg()[0]
    for reason, k in list(tally.reasons.items()) + list(flow.reasons.items()):
        print(f"    {k} × {reason}")
    return Row(
        backend=backend,
        clients=n,
        ceiling=ceiling,
        created_per_s=created / create_wall,
        create_p99=create_p99,
        responses_per_s=responded / respond_wall,
        respond_p50=respond_p50,
        respond_p99=respond_p99,
        flow_responses_per_s=flow.count("respond") / flow_wall,
        flow_p99=float(np.percentile(all_latency, 99)) if all_latency else float("nan"),
        errors=tally.errors + flow.errors,
        retried=tally.retried_503 + flow.retried_503,
        load=f"{load0:.1f}–{load1:.1f}",
    )


@dataclass
class Burst:
    backend: str
    arrivals: int
    wall_s: float
    completed: int
    acknowledged: int
    stored: int
    lost: int
    duplicated: int
    mismatched: int
    errors: int
    retried: int
    p99: float
    reasons: dict[str, int]
    load: str


async def burst(backend: str, url: str, db_url: str, arrivals: int, run: str, kind: str) -> Burst:
    """``arrivals`` participants starting uniformly within one second, each taking the survey."""
    load0 = os.getloadavg()[0]
    tally = Tally()
    async with virtual_clients(url, arrivals, kind) as clients:

        async def arrive(i: int) -> Person | None:
            await asyncio.sleep(i / arrivals)
            return await take_survey(
                clients[i], tally, f"{run}-burst-{i}", np.random.default_rng([11, i])
            )

        t0 = time.perf_counter()
        people = await asyncio.gather(*(arrive(i) for i in range(arrivals)))
        wall = time.perf_counter() - t0
    present = [p for p in people if p is not None]
    stored = stored_responses(db_url, [p.participant_id for p in present])
    acknowledged = {
        (p.participant_id, c): rid for p in present for c, rid in p.acknowledged.items()
    }
    lost = sum(1 for pair in acknowledged if pair not in stored)
    duplicated = sum(1 for ids in stored.values() if len(ids) > 1)
    mismatched = sum(
        1 for pair, rid in acknowledged.items() if pair in stored and stored[pair] != [rid]
    )
    all_latency = [x for values in tally.latency.values() for x in values]
    return Burst(
        backend=backend,
        arrivals=arrivals,
        wall_s=wall,
        completed=sum(1 for p in present if len(p.acknowledged) == CLIPS_EACH),
        acknowledged=len(acknowledged),
        stored=sum(len(ids) for ids in stored.values()),
        lost=lost,
        duplicated=duplicated,
        mismatched=mismatched,
        errors=tally.errors,
        retried=tally.retried_503,
        p99=float(np.percentile(all_latency, 99)) if all_latency else float("nan"),
        reasons=dict(tally.reasons),
        load=f"{load0:.1f}–{os.getloadavg()[0]:.1f}",
    )


@dataclass
class Launch:
    backend: str
    arrivals: int
    seconds: float
    wall_s: float
    completed: int
    acknowledged: int
    stored: int
    lost: int
    duplicated: int
    errors: int
    retried: int
    latency: dict[str, tuple[float, float, float, float, int]]  # kind -> p50, p95, p99, max, n
    reasons: dict[str, int]
    load: str


async def launch(
    backend: str, url: str, db_url: str, arrivals: int, seconds: float, run: str, kind: str
) -> Launch:
    """A study's opening: ``arrivals`` Poisson arrivals over ``seconds``, each participant then
    answering its clips after a think time of 2–4 s each (open loop; seeded)."""
    load0 = os.getloadavg()[0]
    tally = Tally()
    rng = np.random.default_rng(23)
    starts = np.cumsum(rng.exponential(seconds / arrivals, arrivals))
    think = rng.uniform(2.0, 4.0, (arrivals, CLIPS_EACH + 1))
    async with virtual_clients(url, arrivals, kind) as clients:
        t0 = time.perf_counter()

        async def arrive(i: int) -> Person | None:
            await asyncio.sleep(max(0.0, starts[i] - (time.perf_counter() - t0)))
            person = await create(clients[i], tally, f"{run}-launch-{i}")
            if person is None:
                return None
            answers = np.random.default_rng([23, i])
            for k in range(CLIPS_EACH + 1):
                await asyncio.sleep(think[i, k])  # watching the clip, answering
                r = await call(
                    clients[i],
                    tally,
                    "next",
                    "GET",
                    f"/api/v1/participants/{person.participant_id}/next",
                    headers=person.auth,
                )
                if r is None or r.status_code == 204:
                    break
                clip = r.json()["clip_id"]
                person.clips.append(clip)
                await respond(clients[i], tally, person, clip, answers)
            return person

        people = await asyncio.gather(*(arrive(i) for i in range(arrivals)))
        wall = time.perf_counter() - t0
    present = [p for p in people if p is not None]
    stored = stored_responses(db_url, [p.participant_id for p in present])
    acknowledged = {
        (p.participant_id, c): rid for p in present for c, rid in p.acknowledged.items()
    }
    latency = {
        k: (tally.p(k, 50), tally.p(k, 95), tally.p(k, 99), max(v), len(v))
        for k, v in tally.latency.items()
    }
    return Launch(
        backend=backend,
        arrivals=arrivals,
        seconds=seconds,
        wall_s=wall,
        completed=sum(1 for p in present if len(p.acknowledged) == CLIPS_EACH),
        acknowledged=len(acknowledged),
        stored=sum(len(ids) for ids in stored.values()),
        lost=sum(1 for pair in acknowledged if pair not in stored),
        duplicated=sum(1 for ids in stored.values() if len(ids) > 1),
        errors=tally.errors,
        retried=tally.retried_503,
        latency=latency,
        reasons=dict(tally.reasons),
        load=f"{load0:.1f}–{os.getloadavg()[0]:.1f}",
    )


def print_launches(launches: list[Launch]) -> None:
    print(
        "\n| backend | arrivals | over [s] | wall [s] | completed | acknowledged | stored | lost "
        "| duplicated | errors | 503 retried | load avg |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for x in launches:
        print(
            f"| {x.backend} | {x.arrivals} | {x.seconds:g} | {x.wall_s:.1f} | {x.completed} "
            f"| {x.acknowledged} | {x.stored} | {x.lost} | {x.duplicated} | {x.errors} "
            f"| {x.retried} | {x.load} |"
        )
    print("\n| backend | request | n | p50 [ms] | p95 [ms] | p99 [ms] | max [ms] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for x in launches:
        for k in ("create", "next", "respond"):
            if k in x.latency:
                p50, p95, p99, top, n = x.latency[k]
                print(
                    f"| {x.backend} | {k} | {n} | {1e3 * p50:.1f} | {1e3 * p95:.1f} "
                    f"| {1e3 * p99:.1f} | {1e3 * top:.1f} |"
                )


def py_spy(
    server: Server, out: Path, seconds: float, workers: int
) -> subprocess.Popen[bytes] | None:
    exe = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(exe).exists():
        print("  (py-spy not installed: pip install py-spy)")
        return None
    args = [
        exe,
        "record",
        "--pid",
        str(server.process.pid),
        "--duration",
        str(int(seconds)),
        "--rate",
        "200",
        "--format",
        "speedscope",
        "-o",
        str(out),
        "--nonblocking",
    ]
    if workers > 1:
        args.append("--subprocesses")
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def run_backend(
    backend: str, args: argparse.Namespace
) -> tuple[list[Row], Burst | None, Launch | None]:
    kind, workers = ("sqlite", 1) if backend == "sqlite" else ("postgresql", 1)
    if backend == "postgresql-workers":
        workers = args.workers
    label = f"{kind}" + (f", {workers} workers" if workers > 1 else "")
    with tempfile.TemporaryDirectory(prefix="tdbm-load-") as tmp:
        workdir = Path(tmp)
        db_url, drop = prepare_database(kind, workdir, args.postgres_url, args.pythonpath)
        server = None
        try:
            server = start_server(db_url, workdir, workers, args.pythonpath)
            path = "/healthz"
            if httpx.get(server.url + path).status_code == 404:
                path = "/openapi.json"
            run = secrets.token_hex(3)
            rows = []
            for n in args.concurrency:
                ceiling, ctally = asyncio.run(
                    ceiling_rate(server.url, path, n, args.seconds, args.client)
                )
                print(
                    f"  {label}, {n} clients: ceiling {ceiling:.0f} req/s on {path}"
                    f" ({ctally.errors} errors)"
                )
                spy = None
                if args.py_spy:
                    args.py_spy.mkdir(parents=True, exist_ok=True)
                    spy = py_spy(
                        server,
                        args.py_spy / f"{backend}-{n}.speedscope.json",
                        3 * args.seconds,
                        workers,
                    )
                row = asyncio.run(
                    measure(label, server.url, db_url, n, args.seconds, ceiling, run, args.client)
                )
                if spy is not None:
                    spy.wait(60)
                print(
                    f"  {label}, {n} clients: {row.created_per_s:.1f} created/s, "
                    f"{row.responses_per_s:.0f} responses/s, p99 {1e3 * row.respond_p99:.0f} ms,"
                    f" {row.errors} errors"
                )
                rows.append(row)
            result = None
            if args.burst:
                result = asyncio.run(burst(label, server.url, db_url, args.burst, run, args.client))
                print(
                    f"  {label}, burst of {args.burst}: {result.errors} errors, "
                    f"{result.stored}/{result.acknowledged} stored in {result.wall_s:.1f} s"
                )
                for reason, k in result.reasons.items():
                    print(f"    {k} × {reason}")
            opening = None
            if args.launch:
                opening = asyncio.run(
                    launch(
                        label,
                        server.url,
                        db_url,
                        args.launch,
                        args.launch_seconds,
                        run,
                        args.client,
                    )
                )
                print(
                    f"  {label}, launch of {args.launch} in {args.launch_seconds:g} s: "
                    f"{opening.errors} errors, {opening.stored}/{opening.acknowledged} stored"
                )
                for reason, k in opening.reasons.items():
                    print(f"    {k} × {reason}")
            return rows, result, opening
        finally:
            if server is not None:
                server.stop()
            drop()


# --------------------------------------------------------------------------- SQL per request


def sql_profile(backend: str, postgres_url: str) -> None:
    """Statements and time in SQL per request kind, through the app in-process (TestClient)."""
    import warnings

    from sqlalchemy import event

    from app.main import create_app
    from app.settings import Settings

    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient

    with tempfile.TemporaryDirectory(prefix="tdbm-sql-") as tmp:
        db_url, drop = prepare_database(backend, Path(tmp), postgres_url)
        try:
            app = create_app(
                Settings(
                    database_url=db_url, admin_token=ADMIN_TOKEN, clips_per_participant=CLIPS_EACH
                )
            )
            log: list[tuple[str, float]] = []
            starts: dict[int, float] = {}

            @event.listens_for(app.state.engine, "before_cursor_execute")
            def _before(conn: Any, cursor: Any, statement: str, *_: Any) -> None:
                starts[id(cursor)] = time.perf_counter()

            @event.listens_for(app.state.engine, "after_cursor_execute")
            def _after(conn: Any, cursor: Any, statement: str, *_: Any) -> None:
                log.append((statement, time.perf_counter() - starts.pop(id(cursor))))

            rng = np.random.default_rng(0)
            per_kind: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
            with TestClient(app) as client:
                for i in range(30):
                    log.clear()
                    t0 = time.perf_counter()
                    r = client.post("/api/v1/participants", json={"external_id": f"sql-{i}"})
                    per_kind["create"].append(
                        (len(log), sum(t for _, t in log), time.perf_counter() - t0)
                    )
                    if i == 29:
                        create_log = list(log)
                    person = Person(r.json()["participant_id"], r.json()["token"])
                    for _ in range(CLIPS_EACH):
                        log.clear()
                        t0 = time.perf_counter()
                        nxt = client.get(
                            f"/api/v1/participants/{person.participant_id}/next",
                            headers=person.auth,
                        )
                        per_kind["next"].append(
                            (len(log), sum(t for _, t in log), time.perf_counter() - t0)
                        )
                        log.clear()
                        t0 = time.perf_counter()
                        client.post(
                            "/api/v1/responses",
                            headers=person.auth,
                            json=response_body(person.participant_id, nxt.json()["clip_id"], rng),
                        )
                        per_kind["respond"].append(
                            (len(log), sum(t for _, t in log), time.perf_counter() - t0)
                        )
                        respond_log = list(log)
            print(
                f"\nSQL per request on {backend} (in-process, {N_CLIPS} clips, median of "
                "the last 30 participants):"
            )
            print("| request | statements | time in SQL [ms] | request [ms] |")
            print("| --- | --- | --- | --- |")
            for kind, values in per_kind.items():
                arr = np.array(values)
                print(
                    f"| {kind} | {np.median(arr[:, 0]):.0f} | {1e3 * np.median(arr[:, 1]):.2f} "
                    f"| {1e3 * np.median(arr[:, 2]):.2f} |"
                )
            for name, entries in (("create", create_log), ("respond", respond_log)):
                print(f"\nstatements of one {name}:")
                for statement, seconds in entries:
                    one_line = " ".join(statement.split())
                    print(f"  {1e3 * seconds:7.2f} ms  {one_line[:150]}")
        finally:
            drop()


# --------------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--backends",
        default="sqlite,postgresql,postgresql-workers",
        help="comma list of sqlite, postgresql, postgresql-workers",
    )
    parser.add_argument(
        "--concurrency", default="10,50", type=lambda s: [int(x) for x in s.split(",")]
    )
    parser.add_argument("--seconds", type=float, default=8.0, help="length of each phase [s]")
    parser.add_argument("--burst", type=int, default=200, help="arrivals within one second")
    parser.add_argument(
        "--launch", type=int, default=0, help="Poisson arrivals of the open-loop launch (600)"
    )
    parser.add_argument("--launch-seconds", type=float, default=60.0, help="over this long [s]")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn workers (PostgreSQL)")
    parser.add_argument(
        "--postgres-url",
        default=os.environ.get(
            "TDBM_BENCH_POSTGRES_URL", os.environ.get("TDBM_TEST_POSTGRES_URL", DEFAULT_POSTGRES)
        ),
    )
    parser.add_argument(
        "--client",
        choices=("raw", "httpx"),
        default="raw",
        help="raw: one lean keep-alive connection per virtual client (LoopbackClient); httpx: "
        "one shared httpx pool (how the first load measurements were made)",
    )
    parser.add_argument("--sql", action="store_true", help="only count SQL per request")
    parser.add_argument(
        "--pythonpath",
        type=Path,
        default=None,
        help="serve another checkout of the code, e.g. `git archive REV | tar -x -C DIR`",
    )
    parser.add_argument(
        "--py-spy",
        type=Path,
        default=None,
        help="folder for py-spy speedscope profiles of the server",
    )
    args = parser.parse_args()
    backends = args.backends.split(",")
    if args.sql:
        for backend in backends:
            if backend != "postgresql-workers":
                sql_profile(backend, args.postgres_url)
        return
    print(
        f"survey load, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} "
        f"at start; phases of {args.seconds:g} s, {N_CLIPS} clips, {CLIPS_EACH} each, "
        f"{args.client} client"
    )
    rows: list[Row] = []
    bursts: list[Burst] = []
    launches: list[Launch] = []
    for backend in backends:
        got, result, opening = run_backend(backend, args)
        rows += got
        if result is not None:
            bursts.append(result)
        if opening is not None:
            launches.append(opening)
    print(
        "\n| backend | clients | ceiling [req/s] | created/s | create p99 [ms] | responses/s "
        "| % of ceiling | response p50 / p99 [ms] | full flow responses/s | flow p99 [ms] "
        "| errors | 503 retried | load avg |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r.backend} | {r.clients} | {r.ceiling:.0f} | {r.created_per_s:.1f} "
            f"| {1e3 * r.create_p99:.0f} | {r.responses_per_s:.0f} "
            f"| {100 * r.responses_per_s / r.ceiling:.0f}% "
            f"| {1e3 * r.respond_p50:.0f} / {1e3 * r.respond_p99:.0f} "
            f"| {r.flow_responses_per_s:.0f} | {1e3 * r.flow_p99:.0f} | {r.errors} "
            f"| {r.retried} | {r.load} |"
        )
    if bursts:
        print(
            "\n| backend | arrivals in 1 s | wall [s] | completed | acknowledged | stored "
            "| lost | duplicated | id mismatch | errors | 503 retried | p99 [ms] | load avg |"
        )
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for b in bursts:
            print(
                f"| {b.backend} | {b.arrivals} | {b.wall_s:.1f} | {b.completed} "
                f"| {b.acknowledged} | {b.stored} | {b.lost} | {b.duplicated} | {b.mismatched} "
                f"| {b.errors} | {b.retried} | {1e3 * b.p99:.0f} | {b.load} |"
            )
    if launches:
        print_launches(launches)


if __name__ == "__main__":
    main()
