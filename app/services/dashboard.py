"""Figures for the researcher dashboard: participation, responses, histograms, checks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import and_, func, select
from sqlalchemy.orm import Session

from analysis.errors import InputError
from analysis.keys import ATTENTION_KEYS, ATTENTION_RANGE, BEHAVIOR_KEYS, BEHAVIOR_RANGE
from app.models import Clip, Participant, PlaybackEvent, ResponseRow

__all__ = ["DashboardStats", "clip_histograms", "dashboard_stats", "scale_of"]


@dataclass(frozen=True)
class DashboardStats:
    participants_started: int
    participants_completed: int
    responses: int
    clips_active: int
    checks_answered: int
    checks_failed: int
    participants_failing_checks: int
    playback_errors: int


def dashboard_stats(session: Session) -> DashboardStats:
    def count(query: Any) -> int:
        return int(session.scalar(query) or 0)

    failed = and_(
        ResponseRow.check_value.is_not(None), ResponseRow.check_answer != ResponseRow.check_value
    )
    return DashboardStats(
        participants_started=count(select(func.count()).select_from(Participant)),
        participants_completed=count(
            select(func.count())
            .select_from(Participant)
            .where(Participant.completed_at.is_not(None))
        ),
        responses=count(select(func.count()).select_from(ResponseRow)),
        clips_active=count(select(func.count()).select_from(Clip).where(Clip.active)),
        checks_answered=count(
            select(func.count())
            .select_from(ResponseRow)
            .where(ResponseRow.check_value.is_not(None))
        ),
        checks_failed=count(select(func.count()).select_from(ResponseRow).where(failed)),
        participants_failing_checks=count(
            select(func.count(func.distinct(ResponseRow.participant_id))).where(failed)
        ),
        playback_errors=count(select(func.count()).select_from(PlaybackEvent)),
    )


def scale_of(key: str) -> range:
    low, high = BEHAVIOR_RANGE if key in BEHAVIOR_KEYS else ATTENTION_RANGE
    return range(low, high + 1)


def clip_histograms(session: Session, key: str) -> list[dict[str, Any]]:
    """Per clip, how many responses gave each value of ``key`` (a behaviour or attention key)."""
    if key not in (*BEHAVIOR_KEYS, *ATTENTION_KEYS):
        raise InputError(f"key must be one of the ten rating keys; got {key!r}")
    column = getattr(ResponseRow, key)
    counts: dict[str, dict[int, int]] = {}
    for clip_id, value, n in session.execute(
        select(ResponseRow.clip_id, column, func.count()).group_by(ResponseRow.clip_id, column)
    ):
        counts.setdefault(clip_id, {})[int(value)] = int(n)
    rows = []
    for clip_id, active in session.execute(
        select(Clip.clip_id, Clip.active).order_by(Clip.clip_id)
    ):
        per_value = counts.get(clip_id, {})
        values = [per_value.get(v, 0) for v in scale_of(key)]
        total = sum(values)
        mean = (
            sum(v * n for v, n in zip(scale_of(key), values, strict=True)) / total
            if total
            else None
        )
        rows.append(
            {"clip_id": clip_id, "active": active, "counts": values, "n": total, "mean": mean}
        )
    return rows
