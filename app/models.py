"""The database schema: SQLAlchemy 2 typed models on one :class:`Base` (DESIGN §10).

Only the Alembic revisions (``migrations/versions``) create these tables; keep the two in step.

Tables and who relies on them:

``clips``         one row per rendered clip, imported from a renderer manifest
``participants``  one row per person who consented (platform ids, token hash, completion)
``assignments``   which clips a participant sees, in which order (fixed when they start)
``responses``     one row per participant × clip: the six behaviour ratings (−3…3) and four
                  attention ratings (−2…2), named exactly by the keys; append-only
``playback_events`` video errors the participant's page reported
``practice_views`` the practice clip of each participant: played to the end or not, and when
``fits``, ``fit_figures``  mapping results (written by the mapping area)
``admin_sessions``  researcher dashboard logins (the cookie names one; logout revokes it)
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    SmallInteger,
    String,
    Table,
    Text,
    TypeDecorator,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from analysis.keys import ATTENTION_KEYS, ATTENTION_RANGE, BEHAVIOR_KEYS, BEHAVIOR_RANGE

__all__ = [
    "AdminSession",
    "Assignment",
    "Base",
    "Clip",
    "FitRow",
    "FitFigure",
    "Participant",
    "PlaybackEvent",
    "PracticeView",
    "ResponseRow",
    "UTCDateTime",
    "core_table",
    "utcnow",
]


NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware timestamp on every backend.

    PostgreSQL keeps the zone (``timestamptz``); SQLite has no zone type and hands back naive
    values, so they are stored as UTC and read back with ``tzinfo=UTC``.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            # our code's bug, not the caller's input: a plain ValueError (a 500), never a 4xx
            raise ValueError("naive datetime given for a timezone-aware column")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


def core_table(model: type[Base]) -> Table:
    """The Core table of a model, typed as one (SQLAlchemy declares ``__table__`` as any
    ``FromClause``, which ``insert``/``update`` do not accept)."""
    table = model.__table__
    assert isinstance(table, Table)
    return table


class Clip(Base):
    __tablename__ = "clips"

    clip_id: Mapped[str] = mapped_column(String(200), primary_key=True)
    vehicle_id: Mapped[int] = mapped_column(BigInteger)
    source: Mapped[str] = mapped_column(String(500))
    source_sha256: Mapped[str | None] = mapped_column(String(64))
    location: Mapped[str | None] = mapped_column(String(200))
    start_frame: Mapped[int] = mapped_column(BigInteger)
    end_frame: Mapped[int] = mapped_column(BigInteger)
    fps: Mapped[float] = mapped_column(Float)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    duration_s: Mapped[float] = mapped_column(Float)
    #: Absolute paths, resolved at import and checked to lie inside the manifest's folder.
    video_path: Mapped[str] = mapped_column(Text)
    poster_path: Mapped[str | None] = mapped_column(Text)
    #: The ten FEATURE_KEYS over the clip's window; null where the feature is undefined (NaN).
    features: Mapped[dict[str, float | None]] = mapped_column(JSON)
    manifest_path: Mapped[str] = mapped_column(Text)
    renderer: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    imported_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    #: Inactive clips (absent from the latest import of their manifest) get no new assignments.
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    #: The clip's load for balanced assignment (app.services.loads): its stored responses
    #: plus its unrated assignments still held. Kept up to date by the writes that change it,
    #: so starting a participant reads one number per clip instead of counting every row.
    assignment_load: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


class Participant(Base):
    __tablename__ = "participants"
    __table_args__ = (
        # Participants whose unrated clips still count towards the clips' loads: the only
        # rows the start of a new participant scans for holds that have expired.
        Index(
            "ix_participants_holding",
            "created_at",
            sqlite_where=text("completed_at IS NULL AND hold_released_at IS NULL"),
            postgresql_where=text("completed_at IS NULL AND hold_released_at IS NULL"),
        ),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    #: sha256 of the participant's bearer token; the token itself is never stored.
    token_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    consented_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    completed_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    completion_code: Mapped[str] = mapped_column(String(64))
    #: "prolific", "mturk", "direct" (HTML without platform ids) or "api".
    platform: Mapped[str] = mapped_column(String(16))
    external_id: Mapped[str | None] = mapped_column(String(200), index=True)
    study_id: Mapped[str | None] = mapped_column(String(200))
    session_id: Mapped[str | None] = mapped_column(String(200))
    worker_id: Mapped[str | None] = mapped_column(String(200), index=True)
    assignment_id: Mapped[str | None] = mapped_column(String(200))
    hit_id: Mapped[str | None] = mapped_column(String(200))
    #: Seed of this participant's tie-breaking and clip order (reproducible assignment).
    seed: Mapped[int] = mapped_column(BigInteger)
    #: The rule that chose this participant's clips: "balanced" or "adaptive"
    #: (``TDBM_ASSIGNMENT``; app.services.assignment).
    assignment_mode: Mapped[str] = mapped_column(
        String(16), default="balanced", server_default="balanced"
    )
    user_agent: Mapped[str | None] = mapped_column(String(500))
    #: When this unfinished participant's unrated clips stopped counting towards the clips'
    #: loads (``assignment_hold_hours`` after they started); null while they still count.
    hold_released_at: Mapped[datetime | None] = mapped_column(UTCDateTime)


class Assignment(Base):
    __tablename__ = "assignments"
    __table_args__ = (
        UniqueConstraint("participant_id", "clip_id"),
        UniqueConstraint("participant_id", "position"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant_id: Mapped[str] = mapped_column(
        ForeignKey("participants.id", ondelete="CASCADE"), index=True
    )
    clip_id: Mapped[str] = mapped_column(ForeignKey("clips.clip_id"), index=True)
    #: 1-based place in the participant's sequence ("Clip 3 of 10").
    position: Mapped[int] = mapped_column(Integer)
    #: Instructed-response attention check on this page: the value (−3…3) the participant is
    #: told to pick; null when the page has no check.
    check_value: Mapped[int | None] = mapped_column(SmallInteger)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


def _range_check(key: str, bounds: tuple[int, int]) -> CheckConstraint:
    return CheckConstraint(f"{key} BETWEEN {bounds[0]} AND {bounds[1]}", name=f"{key}_range")


class ResponseRow(Base):
    """One participant's ratings of one clip (a row of ``responses``; "Row" keeps it apart from
    an HTTP response). Append-only: rows are never updated."""

    __tablename__ = "responses"
    __table_args__ = (
        UniqueConstraint("participant_id", "clip_id"),
        *(_range_check(k, BEHAVIOR_RANGE) for k in BEHAVIOR_KEYS),
        *(_range_check(k, ATTENTION_RANGE) for k in ATTENTION_KEYS),
        CheckConstraint("watched_s >= 0", name="watched_s_nonnegative"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant_id: Mapped[str] = mapped_column(
        ForeignKey("participants.id", ondelete="CASCADE"), index=True
    )
    clip_id: Mapped[str] = mapped_column(ForeignKey("clips.clip_id"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    #: Seconds of the clip the page saw played (union of played ranges) [s].
    watched_s: Mapped[float] = mapped_column(Float)
    aggressive: Mapped[int] = mapped_column(SmallInteger)
    reckless: Mapped[int] = mapped_column(SmallInteger)
    threatening: Mapped[int] = mapped_column(SmallInteger)
    careful: Mapped[int] = mapped_column(SmallInteger)
    cautious: Mapped[int] = mapped_column(SmallInteger)
    timid: Mapped[int] = mapped_column(SmallInteger)
    following: Mapped[int] = mapped_column(SmallInteger)
    preceding: Mapped[int] = mapped_column(SmallInteger)
    adjacent: Mapped[int] = mapped_column(SmallInteger)
    far: Mapped[int] = mapped_column(SmallInteger)
    #: Attention check on this clip's page: the instructed value and the answer given (both
    #: null when the page had no check). Kept on the row so exports flag it without a join.
    check_value: Mapped[int | None] = mapped_column(SmallInteger)
    check_answer: Mapped[int | None] = mapped_column(SmallInteger)


class PlaybackEvent(Base):
    """A video problem the participant's page reported (error, stall), per participant and clip."""

    __tablename__ = "playback_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant_id: Mapped[str] = mapped_column(
        ForeignKey("participants.id", ondelete="CASCADE"), index=True
    )
    clip_id: Mapped[str | None] = mapped_column(ForeignKey("clips.clip_id"))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    kind: Mapped[str] = mapped_column(String(32))
    detail: Mapped[str | None] = mapped_column(Text)


class PracticeView(Base):
    """A participant's practice clip (instructions page): one row, the first time they leave it.

    ``played_to_end`` is true when the page saw the clip end and reported at least its
    duration − 1 s played (the same slack as a response). False when they went on without it
    (the clip failed to play, or they skipped the page).
    """

    __tablename__ = "practice_views"
    __table_args__ = (CheckConstraint("watched_s >= 0", name="watched_s_nonnegative"),)

    participant_id: Mapped[str] = mapped_column(
        ForeignKey("participants.id", ondelete="CASCADE"), primary_key=True
    )
    #: Null when the study had no clip to practise on.
    clip_id: Mapped[str | None] = mapped_column(ForeignKey("clips.clip_id"))
    played_to_end: Mapped[bool] = mapped_column(Boolean)
    #: Seconds of the practice clip the page saw played [s].
    watched_s: Mapped[float] = mapped_column(Float)
    #: When the participant left the practice page (pressed "Start the survey").
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class FitRow(Base):
    """A stored mapping fit (a row of ``fits``; "Row" keeps it apart from
    :class:`analysis.mapping.Fit`, the fit itself, which ``result`` holds as its payload)."""

    __tablename__ = "fits"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    n_responses: Mapped[int] = mapped_column(Integer)
    n_participants: Mapped[int] = mapped_column(Integer)
    n_clips: Mapped[int] = mapped_column(Integer)
    response_id_min: Mapped[int | None] = mapped_column(Integer)
    response_id_max: Mapped[int | None] = mapped_column(Integer)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: The DESIGN §10 fit payload.
    result: Mapped[dict[str, Any]] = mapped_column(JSON)


class FitFigure(Base):
    __tablename__ = "fit_figures"

    fit_id: Mapped[int] = mapped_column(ForeignKey("fits.id", ondelete="CASCADE"), primary_key=True)
    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    png: Mapped[bytes] = mapped_column(LargeBinary)


class AdminSession(Base):
    """A researcher's dashboard login. The cookie holds a random id; only its hash is stored."""

    __tablename__ = "admin_sessions"

    id_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    #: Token the dashboard's forms and scripts send back (CSRF), unique to this login.
    csrf_token: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime)
    #: Set by logout; a revoked session's cookie opens nothing.
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime)


# The rating columns above are spelled out for typing; this keeps them equal to the shared keys.
assert all(k in ResponseRow.__table__.columns for k in (*BEHAVIOR_KEYS, *ATTENTION_KEYS))
