"""Clip loads: what assignment reads, kept as a counter per clip, and the holds behind them.

Each active clip's *load* is its stored responses plus the unrated assignments still *held*. A
participant holds their unrated clips until they finish, or until a start finds their hold
expired: ``assignment_hold_hours`` after they started, or already
``assignment_unanswered_minutes`` after they started when they have not answered any clip by
then (a start that is never used, such as a flood of anonymous creations, blocks clips for
minutes, not hours). A released hold stays released; the answers of a released participant
still count as responses (:func:`clip_loads` is that definition). A start gives the
participant the ``clips_per_participant`` clips of lowest load, ties broken by a random key
drawn from the participant's own seed, shown in a random order from the same seed; a clip
never twice (the balanced rule, :func:`app.services.assignment.balanced_choice`). With
``TDBM_ASSIGNMENT=adaptive`` the same loads feed the adaptive rule instead (same module).

The loads are kept as a counter per clip (``clips.assignment_load``) by the writes that change
them, so a start reads one number per clip instead of counting every assignment and response:

- a start adds 1 to each clip it assigns (:func:`app.services.participants.create_participant`);
- a response leaves the load as it is (a held assignment becomes a response), except for a
  participant whose hold has already been released, where it adds 1
  (:func:`app.services.responses.submit_response`);
- a start first releases the holds that have expired (unfinished participants older than the
  hold time, or older than the unanswered time with no response): their unrated clips lose 1
  each, once, marked by ``participants.hold_released_at`` (:func:`release_expired_holds`).

:func:`recount_loads` rewrites the counters from the definition (the app does it at start-up,
which also repairs them after a participant was deleted by hand); the tests check the counters
against :func:`clip_loads` after every kind of write.
"""

from __future__ import annotations

from datetime import timedelta
from typing import Any

from sqlalchemy import and_, bindparam, func, select, text, update
from sqlalchemy.orm import Session

from app.db import begin_write
from app.models import Assignment, Clip, Participant, ResponseRow, core_table, utcnow
from app.settings import Settings

__all__ = [
    "ASSIGNMENT_LOCK_KEY",
    "add_load",
    "clip_loads",
    "current_loads",
    "lock_assignment",
    "recount_loads",
    "release_expired_holds",
]

#: Key of PostgreSQL's transaction-scoped advisory lock that serialises assignment, so two
#: participants starting at the same instant see each other's assignments (SQLite's
#: BEGIN IMMEDIATE already serialises writers).
ASSIGNMENT_LOCK_KEY = 0x7D_B0_A5_51


def _unrated_per_clip(*where: Any) -> Any:
    """Clip id → number of assignments (matching ``where``) that have no response yet."""
    return (
        select(Assignment.clip_id, func.count())
        .outerjoin(
            ResponseRow,
            and_(
                ResponseRow.participant_id == Assignment.participant_id,
                ResponseRow.clip_id == Assignment.clip_id,
            ),
        )
        .where(ResponseRow.id.is_(None), *where)
        .group_by(Assignment.clip_id)
    )


def clip_loads(session: Session, settings: Settings) -> dict[str, int]:
    """Active clip id → stored responses + unrated assignments still held, counted from the rows.

    The definition of a clip's load (module docstring); :func:`current_loads` reads the same
    numbers from the counters. Linear in the number of responses and assignments.
    """
    loads = {cid: 0 for cid in session.scalars(select(Clip.clip_id).where(Clip.active))}
    for clip_id, n in session.execute(
        select(ResponseRow.clip_id, func.count()).group_by(ResponseRow.clip_id)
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


def lock_assignment(session: Session) -> None:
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
_ANY_RESPONSE = ResponseRow.__table__.alias("any_response")
_HAS_RESPONSE = (
    select(_ANY_RESPONSE.c.id).where(_ANY_RESPONSE.c.participant_id == Participant.id).exists()
)

#: Holds that have expired (module docstring): unfinished participants, not released yet (the
#: partial index ix_participants_holding), started before the cutoff, or before the unanswered
#: cutoff without a response; marked released, their ids come back.
_RELEASE_HOLDS = (
    update(core_table(Participant))
    .where(
        Participant.__table__.c.completed_at.is_(None),
        Participant.__table__.c.hold_released_at.is_(None),
        (Participant.__table__.c.created_at <= bindparam("cutoff"))
        | (
            (Participant.__table__.c.created_at <= bindparam("unanswered_cutoff"))
            & ~select(ResponseRow.__table__.c.id)
            .where(ResponseRow.__table__.c.participant_id == Participant.__table__.c.id)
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
    add_load(session, {clip_id: -n for clip_id, n in unrated})
    return len(released)


_ADD_ONE_LOAD = (
    update(core_table(Clip))
    .where(Clip.__table__.c.clip_id.in_(bindparam("ids", expanding=True)))
    .values(assignment_load=Clip.__table__.c.assignment_load + bindparam("delta"))
)
_ADD_LOADS = (
    update(core_table(Clip))
    .where(Clip.__table__.c.clip_id == bindparam("cid"))
    .values(assignment_load=Clip.__table__.c.assignment_load + bindparam("delta"))
)


def add_load(session: Session, deltas: dict[str, int]) -> None:
    """Add ``deltas`` (clip id → change) to the clips' counters, inside the caller's write
    transaction (a start, a response of a released participant, a release of holds)."""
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
    lock_assignment(session)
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
    add_load(session, {c: n for c, n in loads.items() if n})
    # Inactive clips keep a load too (a re-activated clip must not look empty).
    inactive = session.execute(
        select(ResponseRow.clip_id, func.count())
        .join(Clip, Clip.clip_id == ResponseRow.clip_id)
        .where(Clip.active.is_(False))
        .group_by(ResponseRow.clip_id)
    ).all()
    add_load(session, dict(inactive))
    session.commit()
