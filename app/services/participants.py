"""A participant's start, token, resumption and progress, without HTTP.

Every public function that writes runs one transaction and commits it. Errors are classes of
the one tree in :mod:`analysis.errors` (the web layer maps them to statuses in
``app.main.ERROR_STATUS``)::

    NoClipsError            (UnavailableError) no active clip to assign
    ResumeNeedsSessionError (ConflictError) a known platform id came back without its attempt id
    AlreadyStartedError     (ConflictError) a new participant under a platform id that has started

A start fixes the participant's assignment from the clips' loads (:mod:`app.services.loads`,
which says what a load is and how a start changes it).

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
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import and_, func, insert, select, update
from sqlalchemy.orm import Session

from analysis.errors import AlreadyStartedError, NoClipsError, ResumeNeedsSessionError
from app.db import begin_write
from app.models import Assignment, Clip, Participant, ResponseRow, core_table, utcnow
from app.security import hash_token
from app.services.assignment import choose_clips
from app.services.loads import add_load, current_loads, lock_assignment, release_expired_holds
from app.settings import Settings
from app.text import normalise_platform_id

__all__ = [
    "CHECK_VALUES",
    "AlreadyStartedError",
    "NextClip",
    "NoClipsError",
    "ResumeNeedsSessionError",
    "Started",
    "authenticate",
    "create_participant",
    "find_resumable",
    "next_clip",
    "participant_progress",
    "reissue_token",
    "seeded_identity",
]

#: Values an instructed-response item may ask for (never the neutral middle, which an
#: inattentive rater picks by default).
CHECK_VALUES = (-3, -2, -1, 1, 2, 3)

_participants, _assignments = core_table(Participant), core_table(Assignment)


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
    lock_assignment(session)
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
    add_load(session, dict.fromkeys(chosen, 1))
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
        select(func.count())
        .select_from(ResponseRow)
        .where(ResponseRow.participant_id == participant.id)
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
            ResponseRow,
            and_(
                ResponseRow.participant_id == Assignment.participant_id,
                ResponseRow.clip_id == Assignment.clip_id,
            ),
        )
        .where(Assignment.participant_id == participant.id, ResponseRow.id.is_(None))
        .order_by(Assignment.position)
        .limit(1)
    ).first()
    if row is None:
        return None
    assignment, clip, n = row
    return NextClip(assignment, clip, assignment.position, int(n))
