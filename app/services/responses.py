"""A participant's answers, without HTTP: responses, completion, playback events.

Every public function that writes runs one transaction and commits it. Errors are classes of
the one tree in :mod:`analysis.errors` (the web layer maps them to statuses in
``app.main.ERROR_STATUS``)::

    NotAssignedError        (NotPermittedError) the clip is not in this participant's assignment
    ResponseConflictError   (ConflictError) a different response for this clip is already stored
    UnknownTokenError       (AuthenticationError) a bearer token that is not the current one
    InvalidResponseError    (InputError) a field is well-formed but wrong here (``field`` names it)

A response is idempotent per participant × clip and never changes; it leaves the clip's load
as it is, except for a participant whose hold was already released (:mod:`app.services.loads`).
"""

from __future__ import annotations

import hmac
from typing import Any

from sqlalchemy import BindParameter, and_, bindparam, func, select, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from analysis.errors import (
    InvalidResponseError,
    NotAssignedError,
    ResponseConflictError,
    UnknownTokenError,
)
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.db import begin_write
from app.models import Assignment, Clip, Participant, PlaybackEvent, ResponseRow, core_table, utcnow
from app.schemas.survey import ResponseIn
from app.security import hash_token
from app.services.loads import add_load

__all__ = [
    "InvalidResponseError",
    "MAX_EVENTS_PER_PARTICIPANT",
    "NotAssignedError",
    "ResponseConflictError",
    "UnknownTokenError",
    "log_playback_event",
    "mark_completed",
    "submit_response",
]

#: Playback events kept per participant (see log_playback_event).
MAX_EVENTS_PER_PARTICIPANT = 200


def _same(response: ResponseRow, body: ResponseIn) -> bool:
    ratings = body.behavior.model_dump() | body.attention.model_dump()
    return (
        all(getattr(response, k) == ratings[k] for k in (*BEHAVIOR_KEYS, *ATTENTION_KEYS))
        and response.watched_s == body.watched_s
        and (response.check_value is None or response.check_answer == body.attention_check)
    )


def _existing(session: Session, participant_id: str, clip_id: str) -> ResponseRow | None:
    return session.scalars(
        select(ResponseRow).where(
            ResponseRow.participant_id == participant_id, ResponseRow.clip_id == clip_id
        )
    ).first()


def _settle_existing(existing: ResponseRow, body: ResponseIn) -> tuple[int, bool]:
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
    core_table(Participant),
    core_table(Assignment),
    core_table(Clip),
    core_table(ResponseRow),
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
    row = _assignment_row(session, dialect, body, participant_id=participant_id, token=token)
    refusal = _refusal(row, body)
    if refusal is not None:
        # A stored response decides first (a replay is a 200, another body a 409).
        existing = _existing(session, participant_id, body.clip_id)
        session.rollback()
        if existing is not None:
            return _settle_existing(existing, body)
        raise refusal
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
        add_load(session, {body.clip_id: 1})
    session.execute(_COMPLETE_IF_DONE, {"pid": participant_id, "now": now})
    session.commit()
    return response_id, True


def _assignment_row(
    session: Session, dialect: str, body: ResponseIn, *, participant_id: str, token: str | None
) -> Any:
    """The submitter's locked row with this clip's assignment (:func:`_locked_row`); rolls back
    and raises :class:`UnknownTokenError` for a token that is not theirs, or
    :class:`NotAssignedError` for another's participant id or a clip not assigned to them."""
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
    return row


def _refusal(row: Any, body: ResponseIn) -> InvalidResponseError | None:
    """Why this body cannot be a new response to the assigned clip (watched too little, or the
    page's attention check unanswered); None when it can."""
    # Allow 1 s of slack for players that stop a frame or two short of the end.
    min_watched = max(0.0, row.duration_s - 1.0)
    if body.watched_s < min_watched:
        return InvalidResponseError(
            "watched_s",
            f"watched_s must be at least {min_watched:g} s (clip {body.clip_id!r} lasts "
            f"{row.duration_s:g} s, minus 1 s); got {body.watched_s:g}",
        )
    if row.check_value is not None and body.attention_check is None:
        return InvalidResponseError(
            "attention_check",
            f"attention_check is required for clip {body.clip_id!r}: this page has an "
            "instructed-response item",
        )
    return None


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
