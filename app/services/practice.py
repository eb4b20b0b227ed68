"""The practice clip of the instructions page, recorded per participant (no HTTP here).

Practice answers are not stored (they only teach the page), but whether the participant
watched the practice clip to its end, how much of it played and when they went on are: a
researcher may want to exclude or compare participants who skipped it.
"""

from __future__ import annotations

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import begin_write
from app.models import Clip, Participant, PracticeView, utcnow

__all__ = ["END_SLACK_S", "record_practice"]

#: Seconds a clip may stop short of its duration and still count as played to the end (the
#: same slack the server allows a response's ``watched_s``).
END_SLACK_S = 1.0


def record_practice(
    session: Session,
    participant: Participant,
    *,
    clip_id: str | None,
    watched_s: float,
    ended: bool,
) -> PracticeView:
    """Store the participant's practice view the first time they leave the page; returns it.

    Parameters
    ----------
    clip_id : str or None
        The practice clip shown (None when the study has none; an unknown id is stored as None).
    watched_s : float
        Seconds of the clip the page saw played [s]; negative or non-finite counts as 0.
    ended : bool
        The page saw the clip's ``ended`` event.

    Later visits (the instructions page as a reminder) leave the first record as it is.
    """
    begin_write(session)
    existing = session.get(PracticeView, participant.id)
    if existing is not None:
        session.rollback()
        return existing
    clip = session.get(Clip, clip_id) if clip_id else None
    watched = watched_s if watched_s == watched_s and 0 <= watched_s < 1e6 else 0.0
    played = bool(ended and clip is not None and watched >= clip.duration_s - END_SLACK_S)
    view = PracticeView(
        participant_id=participant.id,
        clip_id=clip.clip_id if clip is not None else None,
        played_to_end=played,
        watched_s=watched,
        created_at=utcnow(),
    )
    session.add(view)
    try:
        session.commit()
    except IntegrityError:
        # A double click raced this one on PostgreSQL: the first record stands.
        session.rollback()
        first = session.get(PracticeView, participant.id)
        if first is None:
            raise
        return first
    return view
