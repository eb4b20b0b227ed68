"""The participant flow without HTTP: start, assignment, next clip, responses, completion.

Every public function that writes runs one transaction and commits it. Errors are classes of
the one tree in :mod:`analysis.errors` (the web layer maps them to statuses in
``app.main.ERROR_STATUS``)::

    NoClipsError            (UnavailableError) no active clip to assign
    NotAssignedError        (NotPermittedError) the clip is not in this participant's assignment
    ResponseConflictError   (ConflictError) a different response for this clip is already stored
    ResumeNeedsSessionError (ConflictError) a known platform id came back without its attempt id
    AlreadyStartedError     (ConflictError) a new participant under a platform id that has started
    UnknownTokenError       (AuthenticationError) a bearer token that is not the current one
    InvalidResponseError    (InputError) a field is well-formed but wrong here (``field`` names it)

Assignment (fixed when the participant starts): each active clip's *load* is its stored
responses plus the unrated assignments still *held*. A participant holds their unrated clips
until they finish, or until a start finds their hold expired: ``assignment_hold_hours`` after
they started, or already ``assignment_unanswered_minutes`` after they started when they have
not answered any clip by then (a start that is never used, such as a flood of anonymous
creations, blocks clips for minutes, not hours). A released hold stays released; the answers
of a released participant still count as responses (:func:`clip_loads` is that definition).
The participant gets the ``clips_per_participant`` clips of lowest load, ties broken by a
random key drawn from the participant's own seed, shown in a random order from the same seed;
a clip never twice (the balanced rule, :func:`app.services.assignment.balanced_choice`). With
``TDBM_ASSIGNMENT=adaptive`` the same loads feed the adaptive rule instead (same module).

The loads are kept as a counter per clip (``clips.assignment_load``) by the writes that change
them, so a start reads one number per clip instead of counting every assignment and response:

- a start adds 1 to each clip it assigns;
- a response leaves the load as it is (a held assignment becomes a response), except for a
  participant whose hold has already been released, where it adds 1;
- a start first releases the holds that have expired (unfinished participants older than the
  hold time, or older than the unanswered time with no response): their unrated clips lose 1
  each, once, marked by ``participants.hold_released_at``.

:func:`recount_loads` rewrites the counters from the definition (the app does it at start-up,
which also repairs them after a participant was deleted by hand); the tests check the counters
against :func:`clip_loads` after every kind of write.

Resuming (:func:`find_resumable`) needs what only the participant has besides the cookie: the
platform's per-attempt id together with the participant's id (Prolific ``SESSION_ID`` with
``PROLIFIC_PID``; MTurk ``assignmentId`` with ``workerId``). A bare ``PROLIFIC_PID`` or
``workerId`` is public, so it never resumes or revokes anything (:class:`ResumeNeedsSessionError`).
One platform id is one participant: :func:`create_participant` refuses an id that has started
already (:class:`AlreadyStartedError`), checked inside the transaction that serialises starts,
so two arrivals at the same instant cannot both pass. Ids are compared and stored normalised
(:func:`app.text.normalise_platform_id`: NFKC, no zero-width characters, stripped, Prolific's
hexadecimal ids in lower case, MTurk's in upper case).
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import BindParameter, Table, and_, bindparam, func, insert, select, text, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from analysis.errors import (
    AlreadyStartedError,
    InvalidResponseError,
    NoClipsError,
    NotAssignedError,
    ResponseConflictError,
    ResumeNeedsSessionError,
    UnknownTokenError,
)
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.db import begin_write
from app.models import Assignment, Base, Clip, Participant, PlaybackEvent, Response, utcnow
from app.schemas import ResponseIn
from app.security import hash_token
from app.services.assignment import choose_clips
from app.settings import Settings
from app.text import normalise_platform_id

__all__ = [
    "CHECK_VALUES",
    "AlreadyStartedError",
    "InvalidResponseError",
    "NextClip",
    "NoClipsError",
    "NotAssignedError",
    "ResponseConflictError",
    "ResumeNeedsSessionError",
    "Started",
    "UnknownTokenError",
    "authenticate",
    "clip_loads",
    "create_participant",
    "current_loads",
    "find_resumable",
    "log_playback_event",
    "mark_completed",
    "next_clip",
    "participant_progress",
    "recount_loads",
    "reissue_token",
    "release_expired_holds",
    "submit_response",
]

#: Values an instructed-response item may ask for (never the neutral middle, which an
#: inattentive rater picks by default).
CHECK_VALUES = (-3, -2, -1, 1, 2, 3)

#: Playback events kept per participant (see log_playback_event).
MAX_EVENTS_PER_PARTICIPANT = 200

#: Key of PostgreSQL's transaction-scoped advisory lock that serialises assignment, so two
#: participants starting at the same instant see each other's assignments (SQLite's
#: BEGIN IMMEDIATE already serialises writers).
ASSIGNMENT_LOCK_KEY = 0x7D_B0_A5_51


def _table(model: type[Base]) -> Table:
    """The Core table of a model, typed as one (SQLAlchemy declares ``__table__`` as any
    ``FromClause``, which ``insert``/``update`` do not accept)."""
    table = model.__table__
    assert isinstance(table, Table)
    return table


class Started(NamedTuple):
    """What :func:`create_participant` returns; the token is shown once and never stored."""

    participant: Participant
    token: str
    clips_total: int


@dataclass(frozen=True)
class NextClip:
    assignment: Assignment
    clip: Clip
    index: int  #: 1-based position ("Clip 3 of 10")
    total: int


def _unrated_per_clip(*where: Any) -> Any:
    """Clip id → number of assignments (matching ``where``) that have no response yet."""
    return (
        select(Assignment.clip_id, func.count())
        .outerjoin(
            Response,
            and_(
                Response.participant_id == Assignment.participant_id,
                Response.clip_id == Assignment.clip_id,
            ),
        )
        .where(Response.id.is_(None), *where)
        .group_by(Assignment.clip_id)
    )


def clip_loads(session: Session, settings: Settings) -> dict[str, int]:
    """Active clip id → stored responses + unrated assignments still held, counted from the rows.

    The definition of a clip's load (module docstring); :func:`current_loads` reads the same
    numbers from the counters. Linear in the number of responses and assignments.
    """
    loads = {cid: 0 for cid in session.scalars(select(Clip.clip_id).where(Clip.active))}
    for clip_id, n in session.execute(
        select(Response.clip_id, func.count()).group_by(Response.clip_id)
    ):
        if clip_id in loads:
            loads[clip_id] += n
    cutoff, unanswered_cutoff = _hold_cutoffs(settings, utcnow())
    held = _unrated_per_clip(
        Participant.completed_at.is_(None),
        Participant.hold_released_at.is_(None),
        Participant.created_at > cutoff,
        ~and_(Participant.created_at <= unanswered_cutoff, ~_HAS_RESPONSE),
    ).join(Participant, Participant.id == Assignment.participant_id)
    for clip_id, n in session.execute(held):
        if clip_id in loads:
            loads[clip_id] += n
    return loads


_CURRENT_LOADS = select(Clip.__table__.c.clip_id, Clip.__table__.c.assignment_load).where(
    Clip.__table__.c.active
)


def current_loads(session: Session) -> dict[str, int]:
    """Active clip id → load, from the per-clip counters (one row per clip)."""
    return dict(session.execute(_CURRENT_LOADS).all())


def _lock_assignment(session: Session) -> None:
    """Serialise every change of the loads' holds (SQLite: the write lock already does)."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": ASSIGNMENT_LOCK_KEY})


def _hold_cutoffs(settings: Settings, now: Any) -> tuple[Any, Any]:
    """(start time before which every hold has expired, start time before which the hold of a
    participant without a response has expired)."""
    return (
        now - timedelta(hours=settings.assignment_hold_hours),
        now - timedelta(minutes=settings.assignment_unanswered_minutes),
    )


#: Whether the participant of the row has stored a response (the unanswered-hold rule); an
#: alias, so that it correlates with the participant only in queries that join responses.
_ANY_RESPONSE = Response.__table__.alias("any_response")
_HAS_RESPONSE = (
    select(_ANY_RESPONSE.c.id).where(_ANY_RESPONSE.c.participant_id == Participant.id).exists()
)

#: Holds that have expired (module docstring): unfinished participants, not released yet (the
#: partial index ix_participants_holding), started before the cutoff, or before the unanswered
#: cutoff without a response; marked released, their ids come back.
_RELEASE_HOLDS = (
    update(_table(Participant))
    .where(
        Participant.__table__.c.completed_at.is_(None),
        Participant.__table__.c.hold_released_at.is_(None),
        (Participant.__table__.c.created_at <= bindparam("cutoff"))
        | (
            (Participant.__table__.c.created_at <= bindparam("unanswered_cutoff"))
            & ~select(Response.__table__.c.id)
            .where(Response.__table__.c.participant_id == Participant.__table__.c.id)
            .exists()
        ),
    )
    .values(hold_released_at=bindparam("now"))
    .returning(Participant.__table__.c.id)
)


def release_expired_holds(session: Session, settings: Settings) -> int:
    """Stop counting the unrated clips of participants whose hold has expired; returns how many
    participants were released. Runs inside the caller's write transaction."""
    now = utcnow()
    cutoff, unanswered_cutoff = _hold_cutoffs(settings, now)
    released = session.scalars(
        _RELEASE_HOLDS, {"cutoff": cutoff, "unanswered_cutoff": unanswered_cutoff, "now": now}
    ).all()
    if not released:
        return 0
    unrated = session.execute(_unrated_per_clip(Assignment.participant_id.in_(released))).all()
    _add_load(session, {clip_id: -n for clip_id, n in unrated})
    return len(released)


_ADD_ONE_LOAD = (
    update(_table(Clip))
    .where(Clip.__table__.c.clip_id.in_(bindparam("ids", expanding=True)))
    .values(assignment_load=Clip.__table__.c.assignment_load + bindparam("delta"))
)
_ADD_LOADS = (
    update(_table(Clip))
    .where(Clip.__table__.c.clip_id == bindparam("cid"))
    .values(assignment_load=Clip.__table__.c.assignment_load + bindparam("delta"))
)


def _add_load(session: Session, deltas: dict[str, int]) -> None:
    # Core statements: with a list of parameters the ORM would read an update as a bulk update
    # by primary key. Sorted, so concurrent writers lock clip rows in one order.
    if len(set(deltas.values())) == 1:  # a start: +1 on each assigned clip, one statement
        (delta,) = set(deltas.values())
        session.execute(_ADD_ONE_LOAD, {"ids": sorted(deltas), "delta": delta})
    elif deltas:
        session.execute(_ADD_LOADS, [{"cid": c, "delta": d} for c, d in sorted(deltas.items())])


def recount_loads(session: Session, settings: Settings) -> None:
    """Rewrite every clip's counter and every hold flag from the rows (:func:`clip_loads`).

    Cheap once (linear in the rows); the app runs it at start-up, so the counters also follow a
    change of ``assignment_hold_hours`` and a participant deleted by hand.
    """
    begin_write(session)
    _lock_assignment(session)
    now = utcnow()
    cutoff, unanswered_cutoff = _hold_cutoffs(settings, now)
    # Holds that would not have expired under these settings (a longer hold time) come back;
    # then the rule releases what it releases at a start.
    session.execute(
        update(Participant)
        .where(Participant.created_at > cutoff, Participant.hold_released_at.is_not(None))
        .where((Participant.created_at > unanswered_cutoff) | _HAS_RESPONSE)
        .values(hold_released_at=None)
        .execution_options(synchronize_session=False)
    )
    session.execute(
        _RELEASE_HOLDS, {"cutoff": cutoff, "unanswered_cutoff": unanswered_cutoff, "now": now}
    )
    loads = clip_loads(session, settings)
    session.execute(update(Clip).values(assignment_load=0))
    _add_load(session, {c: n for c, n in loads.items() if n})
    # Inactive clips keep a load too (a re-activated clip must not look empty).
    inactive = session.execute(
        select(Response.clip_id, func.count())
        .join(Clip, Clip.clip_id == Response.clip_id)
        .where(Clip.active.is_(False))
        .group_by(Response.clip_id)
    ).all()
    _add_load(session, dict(inactive))
    session.commit()


def seeded_identity(assignment_seed: int, ordinal: int) -> tuple[int, str]:
    """The assignment seed and participant id of the ``ordinal``-th participant (0-based) of a
    seeded study (``TDBM_ASSIGNMENT_SEED``): a digest of both, so neither depends on the clock,
    the process or the other participants."""
    digest = hashlib.sha256(f"tdbm-participant:{assignment_seed}:{ordinal}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1, digest[8:20].hex()


def _new_identity(session: Session, settings: Settings, seed: int | None) -> tuple[int, str]:
    """A new participant's (seed, id): given seed or random, unless the study is seeded."""
    if settings.assignment_seed is None:
        return (secrets.randbits(63) if seed is None else seed), secrets.token_hex(12)
    # inside the write transaction and the assignment lock, so the count is this arrival's
    ordinal = session.scalar(select(func.count()).select_from(Participant)) or 0
    derived_seed, participant_id = seeded_identity(settings.assignment_seed, int(ordinal))
    return (derived_seed if seed is None else seed), participant_id


def create_participant(
    session: Session,
    settings: Settings,
    *,
    platform: str,
    external_id: str | None = None,
    study_id: str | None = None,
    session_id: str | None = None,
    worker_id: str | None = None,
    assignment_id: str | None = None,
    hit_id: str | None = None,
    user_agent: str | None = None,
    seed: int | None = None,
) -> Started:
    """Store a consenting participant with their clip assignment; returns it and its token.

    One write transaction: release expired holds, read the loads, choose, insert the
    participant and its assignments, add the new holds to the loads. The token
    (``"<participant_id>.<secret>"``) is returned once; only its hash is stored.
    """
    external_id = normalise_platform_id(external_id)
    worker_id = normalise_platform_id(worker_id, platform="mturk")
    begin_write(session)
    _lock_assignment(session)
    _refuse_started(session, external_id=external_id, study_id=study_id, worker_id=worker_id)
    release_expired_holds(session, settings)
    loads = current_loads(session)
    if not loads:
        session.rollback()
        raise NoClipsError("no clips have been imported yet (tdbm clips import DIR/manifest.json)")
    seed, participant_id = _new_identity(session, settings, seed)
    rng = np.random.default_rng(seed)
    chosen, mode = choose_clips(session, settings, loads, rng)
    n_checks = min(settings.attention_checks, len(chosen))
    check_positions = set((rng.choice(len(chosen), n_checks, replace=False) + 1).tolist())
    token = f"{participant_id}.{secrets.token_urlsafe(24)}"
    now = utcnow()
    participant = Participant(
        id=participant_id,
        token_hash=hash_token(token),
        created_at=now,
        consented_at=now,
        completion_code=settings.completion_code or secrets.token_hex(5).upper(),
        platform=platform,
        external_id=external_id,
        study_id=study_id,
        session_id=session_id,
        worker_id=worker_id,
        assignment_id=assignment_id,
        hit_id=hit_id,
        seed=seed,
        assignment_mode=mode,
        user_agent=(user_agent or "")[:500] or None,
    )
    # Core inserts: the ORM's unit of work cost more than the SQL here (bench/survey_load.py).
    session.execute(
        insert(_participants),
        [{c.key: getattr(participant, c.key) for c in _participants.columns}],
    )
    session.execute(
        insert(_assignments),
        [
            {
                "participant_id": participant_id,
                "clip_id": clip_id,
                "position": position,
                "check_value": int(rng.choice(CHECK_VALUES))
                if position in check_positions
                else None,
                "created_at": now,
            }
            for position, clip_id in enumerate(chosen, start=1)
        ],
    )
    _add_load(session, dict.fromkeys(chosen, 1))
    session.commit()
    return Started(participant, token, len(chosen))


def _platform_match(
    external_id: str | None, study_id: str | None, worker_id: str | None
) -> Any | None:
    """The WHERE clause of "this platform id" (None when there is none): a ``PROLIFIC_PID``
    within its ``STUDY_ID`` when one is given, else an MTurk ``workerId``."""
    if external_id:
        public = Participant.external_id == external_id
        return and_(public, Participant.study_id == study_id) if study_id else public
    if worker_id:
        return Participant.worker_id == worker_id
    return None


def _refuse_started(
    session: Session, *, external_id: str | None, study_id: str | None, worker_id: str | None
) -> None:
    """Raise :class:`AlreadyStartedError` (rolling back) when this platform id has a participant."""
    where = _platform_match(external_id, study_id, worker_id)
    if where is None or session.scalar(select(Participant.id).where(where).limit(1)) is None:
        return
    session.rollback()
    raise AlreadyStartedError(
        f"platform id {external_id or worker_id!r} has already started this study; resume in "
        "the browser you started in, or with the full link from the platform (it carries the "
        "session id)"
    )


def reissue_token(session: Session, participant: Participant) -> str:
    """A fresh token for a participant resuming from a new browser (the old one stops working)."""
    token = f"{participant.id}.{secrets.token_urlsafe(24)}"
    begin_write(session)
    session.execute(
        update(Participant)
        .where(Participant.id == participant.id)
        .values(token_hash=hash_token(token))
    )
    session.commit()
    participant.token_hash = hash_token(token)
    return token


#: What the id part of a token may be (participant ids are 24 hexadecimal digits).
_TOKEN_ID = re.compile(r"[0-9A-Za-z_-]{1,32}")


def authenticate(session: Session, token: str | None) -> Participant | None:
    """The participant whose bearer token (or cookie) this is; None for an unknown, malformed or
    revoked token. Ends the read transaction it opens."""
    if not token:
        return None
    participant_id = token.partition(".")[0]
    if not _TOKEN_ID.fullmatch(participant_id):
        return None  # never reaches the database (a cookie may carry NUL: PostgreSQL refuses it)
    participant = session.get(Participant, participant_id)
    session.commit()
    if participant is None or not hmac.compare_digest(participant.token_hash, hash_token(token)):
        return None
    return participant


def find_resumable(
    session: Session,
    *,
    external_id: str | None = None,
    session_id: str | None = None,
    study_id: str | None = None,
    worker_id: str | None = None,
    assignment_id: str | None = None,
) -> Participant | None:
    """The participant who is coming back with this platform attempt (module docstring).

    Prolific: ``external_id`` (PROLIFIC_PID) with ``session_id`` (SESSION_ID), and
    ``study_id`` when given; MTurk: ``worker_id`` with ``assignment_id``. Returns None when the
    attempt is new (a new participant may start).

    Raises
    ------
    ResumeNeedsSessionError
        The platform id has taken part already but the attempt id is missing: resuming would
        hand the session to anyone who knows the (public) platform id.
    AlreadyStartedError
        The platform id has taken part already under another attempt id.
    """
    external_id = normalise_platform_id(external_id)
    worker_id = normalise_platform_id(worker_id, platform="mturk")
    public = _platform_match(external_id, study_id, worker_id)
    if public is None:
        return None
    if external_id:
        attempt, same_attempt = session_id, Participant.session_id == session_id
    else:
        attempt, same_attempt = assignment_id, Participant.assignment_id == assignment_id
    if not attempt:
        known = session.scalar(select(Participant.id).where(public).limit(1))
        session.commit()
        if known is not None:
            raise ResumeNeedsSessionError(
                "this platform id has already started the study; open the study from the "
                "browser you started in, or with the full link from the platform (it carries "
                "the session id)"
            )
        return None
    found = session.scalars(
        select(Participant)
        .where(public, same_attempt)
        .order_by(Participant.created_at.desc())
        .limit(1)
    ).first()
    if found is None:  # another attempt of a known id would be a second participant
        _refuse_started(session, external_id=external_id, study_id=study_id, worker_id=worker_id)
    session.commit()
    return found


def participant_progress(session: Session, participant: Participant) -> tuple[int, int]:
    """(clips rated, clips assigned)."""
    rated = session.scalar(
        select(func.count()).select_from(Response).where(Response.participant_id == participant.id)
    )
    total = session.scalar(
        select(func.count())
        .select_from(Assignment)
        .where(Assignment.participant_id == participant.id)
    )
    return int(rated or 0), int(total or 0)


def next_clip(session: Session, participant: Participant) -> NextClip | None:
    """The first assigned clip (by position) not yet rated, or None when all are."""
    total = (
        select(func.count())
        .select_from(Assignment)
        .where(Assignment.participant_id == participant.id)
        .scalar_subquery()
    )
    row = session.execute(
        select(Assignment, Clip, total)
        .join(Clip, Clip.clip_id == Assignment.clip_id)
        .outerjoin(
            Response,
            and_(
                Response.participant_id == Assignment.participant_id,
                Response.clip_id == Assignment.clip_id,
            ),
        )
        .where(Assignment.participant_id == participant.id, Response.id.is_(None))
        .order_by(Assignment.position)
        .limit(1)
    ).first()
    if row is None:
        return None
    assignment, clip, n = row
    return NextClip(assignment, clip, assignment.position, int(n))


def _same(response: Response, body: ResponseIn) -> bool:
    ratings = body.behavior.model_dump() | body.attention.model_dump()
    return (
        all(getattr(response, k) == ratings[k] for k in (*BEHAVIOR_KEYS, *ATTENTION_KEYS))
        and response.watched_s == body.watched_s
        and (response.check_value is None or response.check_answer == body.attention_check)
    )


def _existing(session: Session, participant_id: str, clip_id: str) -> Response | None:
    return session.scalars(
        select(Response).where(
            Response.participant_id == participant_id, Response.clip_id == clip_id
        )
    ).first()


def _settle_existing(existing: Response, body: ResponseIn) -> tuple[int, bool]:
    if _same(existing, body):
        return existing.id, False
    raise ResponseConflictError(
        f"clip {body.clip_id!r} already has a different response "
        f"(response_id {existing.id}) from participant {body.participant_id!r}; "
        "responses cannot be changed"
    )


# The statements of a submission, built once: a response is the hottest write of a study, and
# building, caching and compiling ORM statements per request cost more than running them
# (bench/survey_load.py). Core tables, bound parameters.
_participants, _assignments, _clips, _responses = (
    _table(Participant),
    _table(Assignment),
    _table(Clip),
    _table(Response),
)
_RESPONSE_VALUES: dict[str, BindParameter[Any]] = {
    c.key: bindparam(c.key) for c in _responses.columns if c.key != "id"
}


def _locked_row(for_update: bool) -> Any:
    """The participant's token hash and hold flag with this clip's assignment and duration (null
    when the clip is not theirs); on PostgreSQL it locks the participant's row."""
    statement = (
        select(
            _participants.c.token_hash,
            _participants.c.hold_released_at,
            _assignments.c.id.label("assignment_id"),
            _assignments.c.check_value,
            _clips.c.duration_s,
        )
        .select_from(_participants)
        .outerjoin(
            _assignments,
            and_(
                _assignments.c.participant_id == _participants.c.id,
                _assignments.c.clip_id == bindparam("clip_id"),
            ),
        )
        .outerjoin(_clips, _clips.c.clip_id == _assignments.c.clip_id)
        .where(_participants.c.id == bindparam("participant_id"))
    )
    return statement.with_for_update(of=_participants) if for_update else statement


_LOCKED_ROW = {"postgresql": _locked_row(True), "sqlite": _locked_row(False)}
_INSERT_ONCE = {
    name: dialect_insert(_responses)
    .values(_RESPONSE_VALUES)
    .on_conflict_do_nothing(index_elements=["participant_id", "clip_id"])
    .returning(_responses.c.id)
    for name, dialect_insert in (("postgresql", pg_insert), ("sqlite", sqlite_insert))
}
#: Completion in one statement: set once, when the participant has as many responses as
#: assignments (run after their row is locked, so it counts every earlier response).
_COMPLETE_IF_DONE = (
    update(_participants)
    .where(
        _participants.c.id == bindparam("pid"),
        _participants.c.completed_at.is_(None),
        select(func.count())
        .select_from(_responses)
        .where(_responses.c.participant_id == bindparam("pid"))
        .scalar_subquery()
        >= select(func.count())
        .select_from(_assignments)
        .where(_assignments.c.participant_id == bindparam("pid"))
        .scalar_subquery(),
    )
    .values(completed_at=bindparam("now"))
)


def submit_response(
    session: Session, body: ResponseIn, *, participant_id: str, token: str | None = None
) -> tuple[int, bool]:
    """Store one response; returns (response_id, created). Idempotent per participant × clip.

    One write transaction of three statements: the participant's row (locked on PostgreSQL;
    SQLite's write lock already serialises) with the assignment, the insert unless the pair is
    stored, completion when this was their last clip; then the commit. The same body again
    returns the stored id with ``created=False``; a different body raises
    :class:`ResponseConflictError`.

    Parameters
    ----------
    participant_id : str
        Who submits (already authenticated, as the pages' cookie is), unless ``token`` is given.
    token : str, optional
        The bearer token to check in the same locked read (the API): :class:`UnknownTokenError`
        when it is not that participant's current token.
    """
    begin_write(session)
    dialect = session.get_bind().dialect.name
    row = session.execute(
        _LOCKED_ROW[dialect], {"participant_id": participant_id, "clip_id": body.clip_id}
    ).first()
    if token is not None and (
        row is None or not hmac.compare_digest(row.token_hash, hash_token(token))
    ):
        session.rollback()
        raise UnknownTokenError("unknown or revoked participant token")
    if body.participant_id != participant_id:
        session.rollback()
        raise NotAssignedError(
            f"participant_id {body.participant_id!r} does not match the bearer token's "
            f"participant {participant_id!r}"
        )
    if row is None or row.assignment_id is None:
        session.rollback()
        raise NotAssignedError(
            f"clip {body.clip_id!r} is not assigned to participant {participant_id!r}"
        )
    # Allow 1 s of slack for players that stop a frame or two short of the end.
    min_watched = max(0.0, row.duration_s - 1.0)
    too_short = body.watched_s < min_watched
    check_missing = row.check_value is not None and body.attention_check is None
    if too_short or check_missing:
        # A stored response decides first (a replay is a 200, another body a 409).
        existing = _existing(session, participant_id, body.clip_id)
        session.rollback()
        if existing is not None:
            return _settle_existing(existing, body)
        if too_short:
            raise InvalidResponseError(
                "watched_s",
                f"watched_s must be at least {min_watched:g} s (clip {body.clip_id!r} lasts "
                f"{row.duration_s:g} s, minus 1 s); got {body.watched_s:g}",
            )
        raise InvalidResponseError(
            "attention_check",
            f"attention_check is required for clip {body.clip_id!r}: this page has an "
            "instructed-response item",
        )
    now = utcnow()
    response_id = session.scalar(
        _INSERT_ONCE[dialect],
        {
            "participant_id": participant_id,
            "clip_id": body.clip_id,
            "created_at": now,
            "watched_s": body.watched_s,
            "check_value": row.check_value,
            "check_answer": body.attention_check if row.check_value is not None else None,
            **body.behavior.model_dump(),
            **body.attention.model_dump(),
        },
    )
    if response_id is None:
        existing = _existing(session, participant_id, body.clip_id)
        session.rollback()
        if existing is None:  # cannot happen under the row lock; never report a false 200
            raise RuntimeError(f"response for {participant_id}/{body.clip_id} vanished")
        return _settle_existing(existing, body)
    if row.hold_released_at is not None:
        # This clip's hold was released when the participant's hold time ran out; the rating
        # that has now arrived counts again.
        _add_load(session, {body.clip_id: 1})
    session.execute(_COMPLETE_IF_DONE, {"pid": participant_id, "now": now})
    session.commit()
    return response_id, True


def mark_completed(session: Session, participant: Participant) -> None:
    """Set ``completed_at`` once (inside the caller's write transaction; it commits)."""
    if participant.completed_at is None:
        now = utcnow()
        session.execute(
            update(Participant)
            .where(Participant.id == participant.id, Participant.completed_at.is_(None))
            .values(completed_at=now)
        )
        participant.completed_at = now


def log_playback_event(
    session: Session,
    participant: Participant,
    *,
    clip_id: str | None,
    kind: str,
    detail: str | None,
) -> PlaybackEvent | None:
    """Record a video problem the page reported (unknown clip ids are kept as null).

    At most :data:`MAX_EVENTS_PER_PARTICIPANT` are kept per participant, so a page stuck in a
    stall loop cannot flood the table; returns None for the ones dropped.
    """
    begin_write(session)
    stored = session.scalar(
        select(func.count())
        .select_from(PlaybackEvent)
        .where(PlaybackEvent.participant_id == participant.id)
    )
    if (stored or 0) >= MAX_EVENTS_PER_PARTICIPANT:
        session.rollback()
        return None
    if clip_id is not None and session.get(Clip, clip_id) is None:
        detail = f"[unknown clip {clip_id[:200]!r}] {detail or ''}"
        clip_id = None
    event = PlaybackEvent(
        participant_id=participant.id,
        clip_id=clip_id,
        created_at=utcnow(),
        kind=kind,
        detail=(detail or None) and detail[:2000],
    )
    session.add(event)
    session.commit()
    return event
