"""The participant flow without HTTP: start, assignment, next clip, responses, completion.

Every public function that writes runs one transaction and commits it. Errors are the
:class:`SurveyError` tree below; the web layer maps each to its status code::

    SurveyError
    ├── NoClipsError          (503) no active clip to assign
    ├── NotAssignedError      (403) the clip is not in this participant's assignment
    ├── ResponseConflictError (409) a different response for this clip is already stored
    └── InvalidResponseError  (422) a field is well-formed but wrong here (``field`` names it)

Assignment (fixed when the participant starts): each active clip's *load* is its stored
responses plus unrated assignments of participants who started less than
``assignment_hold_hours`` ago and have not finished. The participant gets the
``clips_per_participant`` clips of lowest load, ties broken by a random key drawn from the
participant's own seed, shown in a random order from the same seed; a clip never twice.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
from sqlalchemy import and_, func, select, text, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.db import begin_write
from app.models import Assignment, Clip, Participant, PlaybackEvent, Response, utcnow
from app.schemas import ResponseIn
from app.security import hash_token
from app.settings import Settings

__all__ = [
    "CHECK_VALUES",
    "InvalidResponseError",
    "NextClip",
    "NoClipsError",
    "NotAssignedError",
    "ResponseConflictError",
    "SurveyError",
    "clip_loads",
    "create_participant",
    "find_resumable",
    "log_playback_event",
    "mark_completed",
    "next_clip",
    "participant_progress",
    "reissue_token",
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


class SurveyError(Exception):
    """Base of every error the participant flow raises; ``status_code`` is its HTTP status."""

    status_code = 400

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class NoClipsError(SurveyError):
    """Raised when a participant starts but no active clip exists."""

    status_code = 503


class NotAssignedError(SurveyError):
    """Raised when a response names a clip that is not assigned to the participant."""

    status_code = 403


class ResponseConflictError(SurveyError):
    """Raised when a participant resubmits a clip with a different body."""

    status_code = 409


class InvalidResponseError(SurveyError):
    """Raised when a well-formed field is wrong for this clip (e.g. ``watched_s`` too short)."""

    status_code = 422

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(detail)
        self.field = field


@dataclass(frozen=True)
class NextClip:
    assignment: Assignment
    clip: Clip
    index: int  #: 1-based position ("Clip 3 of 10")
    total: int


def clip_loads(session: Session, settings: Settings) -> dict[str, int]:
    """Active clip id → stored responses + unrated assignments still held (module docstring)."""
    loads = {cid: 0 for cid in session.scalars(select(Clip.clip_id).where(Clip.active))}
    for clip_id, n in session.execute(
        select(Response.clip_id, func.count()).group_by(Response.clip_id)
    ):
        if clip_id in loads:
            loads[clip_id] += n
    cutoff = utcnow() - timedelta(hours=settings.assignment_hold_hours)
    held = (
        select(Assignment.clip_id, func.count())
        .join(Participant, Participant.id == Assignment.participant_id)
        .outerjoin(
            Response,
            and_(
                Response.participant_id == Assignment.participant_id,
                Response.clip_id == Assignment.clip_id,
            ),
        )
        .where(Response.id.is_(None), Participant.completed_at.is_(None))
        .where(Participant.created_at > cutoff)
        .group_by(Assignment.clip_id)
    )
    for clip_id, n in session.execute(held):
        if clip_id in loads:
            loads[clip_id] += n
    return loads


def _choose_clips(loads: dict[str, int], n: int, rng: np.random.Generator) -> list[str]:
    ids = sorted(loads)  # a fixed order so the seed alone decides the tie-breaks
    tie_keys = rng.random(len(ids))
    ranked = sorted(range(len(ids)), key=lambda i: (loads[ids[i]], tie_keys[i]))
    chosen = [ids[i] for i in ranked[:n]]
    return [chosen[i] for i in rng.permutation(len(chosen))]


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
) -> tuple[Participant, str]:
    """Store a consenting participant with their clip assignment; returns it and its token.

    The token (``"<participant_id>.<secret>"``) is returned once; only its hash is stored.
    """
    begin_write(session)
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": ASSIGNMENT_LOCK_KEY})
    loads = clip_loads(session, settings)
    if not loads:
        session.rollback()
        raise NoClipsError("no clips have been imported yet (tdbm clips import DIR/manifest.json)")
    seed = secrets.randbits(63) if seed is None else seed
    rng = np.random.default_rng(seed)
    chosen = _choose_clips(loads, settings.clips_per_participant, rng)
    n_checks = min(settings.attention_checks, len(chosen))
    check_positions = set((rng.choice(len(chosen), n_checks, replace=False) + 1).tolist())
    participant_id = secrets.token_hex(12)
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
        user_agent=(user_agent or "")[:500] or None,
    )
    session.add(participant)
    session.flush()
    for position, clip_id in enumerate(chosen, start=1):
        check = int(rng.choice(CHECK_VALUES)) if position in check_positions else None
        session.add(
            Assignment(
                participant_id=participant_id,
                clip_id=clip_id,
                position=position,
                check_value=check,
                created_at=now,
            )
        )
    session.commit()
    return participant, token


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


def find_resumable(
    session: Session, *, external_id: str | None, study_id: str | None, worker_id: str | None
) -> Participant | None:
    """The latest participant with these platform ids (coming back with the same link)."""
    if external_id:
        query = select(Participant).where(Participant.external_id == external_id)
        if study_id:
            query = query.where(Participant.study_id == study_id)
    elif worker_id:
        query = select(Participant).where(Participant.worker_id == worker_id)
    else:
        return None
    return session.scalars(query.order_by(Participant.created_at.desc()).limit(1)).first()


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
    total = session.scalar(
        select(func.count())
        .select_from(Assignment)
        .where(Assignment.participant_id == participant.id)
    )
    row = session.execute(
        select(Assignment, Clip)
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
    assignment, clip = row
    return NextClip(assignment, clip, assignment.position, int(total or 0))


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


def _settle_existing(existing: Response, body: ResponseIn) -> tuple[Response, bool]:
    if _same(existing, body):
        return existing, False
    raise ResponseConflictError(
        f"clip {body.clip_id!r} already has a different response "
        f"(response_id {existing.id}) from participant {body.participant_id!r}; "
        "responses cannot be changed"
    )


def submit_response(
    session: Session, participant: Participant, body: ResponseIn
) -> tuple[Response, bool]:
    """Store one response; returns (row, created). Idempotent per participant × clip.

    The same body again returns the stored row with ``created=False``; a concurrent duplicate
    that loses the race on the unique constraint does the same after its rollback.
    """
    if body.participant_id != participant.id:
        raise NotAssignedError(
            f"participant_id {body.participant_id!r} does not match the bearer token's "
            f"participant {participant.id!r}"
        )
    begin_write(session)
    # One participant's submissions queue on their row (PostgreSQL; SQLite's write lock already
    # serialises), so the count that decides completion sees every earlier response.
    session.execute(
        select(Participant.id).where(Participant.id == participant.id).with_for_update()
    )
    row = session.execute(
        select(Assignment, Clip)
        .join(Clip, Clip.clip_id == Assignment.clip_id)
        .where(Assignment.participant_id == participant.id, Assignment.clip_id == body.clip_id)
    ).first()
    if row is None:
        session.rollback()
        raise NotAssignedError(
            f"clip {body.clip_id!r} is not assigned to participant {participant.id!r}"
        )
    assignment, clip = row
    existing = _existing(session, participant.id, body.clip_id)
    if existing is not None:
        session.rollback()
        return _settle_existing(existing, body)
    # Allow 1 s of slack for players that stop a frame or two short of the end.
    min_watched = max(0.0, clip.duration_s - 1.0)
    if body.watched_s < min_watched:
        session.rollback()
        raise InvalidResponseError(
            "watched_s",
            f"watched_s must be at least {min_watched:g} s (clip {clip.clip_id!r} lasts "
            f"{clip.duration_s:g} s, minus 1 s); got {body.watched_s:g}",
        )
    if assignment.check_value is not None and body.attention_check is None:
        session.rollback()
        raise InvalidResponseError(
            "attention_check",
            f"attention_check is required for clip {clip.clip_id!r}: this page has an "
            "instructed-response item",
        )
    ratings = body.behavior.model_dump() | body.attention.model_dump()
    response = Response(
        participant_id=participant.id,
        clip_id=clip.clip_id,
        created_at=utcnow(),
        watched_s=body.watched_s,
        check_value=assignment.check_value,
        check_answer=body.attention_check if assignment.check_value is not None else None,
        **ratings,
    )
    session.add(response)
    try:
        session.flush()
        rated, total = participant_progress(session, participant)
        if rated >= total:
            mark_completed(session, participant)
        session.commit()
    except IntegrityError:
        # Lost a race with an identical (or conflicting) submission: the winner's row decides.
        session.rollback()
        existing = _existing(session, participant.id, body.clip_id)
        if existing is None:
            raise
        session.rollback()
        return _settle_existing(existing, body)
    return response, True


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
