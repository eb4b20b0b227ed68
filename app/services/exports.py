"""Researcher exports (DESIGN §10): one row per response, as dicts, CSV or JSON.

The CSV is safe to open in a spreadsheet: a text cell that begins with ``=``, ``+``, ``-``,
``@``, a tab or a carriage return would be run as a formula by Excel, LibreOffice or Google
Sheets (platform ids come from the participant's URL, so anyone can put ``=HYPERLINK(…)``
there). Such cells get a leading ``'`` (the OWASP rule for CSV injection), which spreadsheets
show as text; a script reading the file drops it from those cells. Numbers (the ratings, −3…3) are
never touched: only text cells are prefixed. The JSON export is exact.
"""

from __future__ import annotations

import csv
import io
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_SETS
from app.models import Clip, Participant, PracticeView, ResponseRow

__all__ = [
    "FORMULA_TRIGGERS",
    "RESPONSE_COLUMNS",
    "clip_rows",
    "neutralise_cell",
    "response_rows",
    "responses_csv",
]

#: First characters that make a spreadsheet read a cell as a formula (OWASP, CSV injection).
FORMULA_TRIGGERS = ("=", "+", "-", "@", "\t", "\r")

#: Columns of ``GET /api/v1/responses``: the §10 set first, then participant ids and the
#: attention-check flags (``attention_check_passed`` is empty when the page had no check), the
#: rule that chose the participant's clips (``balanced`` or ``adaptive``), then the participant's
#: practice clip (empty when they never left the practice page).
RESPONSE_COLUMNS: tuple[str, ...] = (
    "response_id",
    "participant_id",
    "clip_id",
    "created_at",
    "watched_s",
    *BEHAVIOR_KEYS,
    *ATTENTION_KEYS,
    "attention_check_value",
    "attention_check_answer",
    "attention_check_passed",
    "external_id",
    "study_id",
    "session_id",
    "worker_id",
    "platform",
    "assignment_mode",
    "practice_played_to_end",
    "practice_watched_s",
    "practice_at",
)


def response_rows(session: Session) -> list[dict[str, Any]]:
    """Every stored response in id order."""
    rows = session.execute(
        select(ResponseRow, Participant, PracticeView)
        .join(Participant, Participant.id == ResponseRow.participant_id)
        .outerjoin(PracticeView, PracticeView.participant_id == ResponseRow.participant_id)
        .order_by(ResponseRow.id)
    ).all()
    out = []
    for response, participant, practice in rows:
        passed = (
            None if response.check_value is None else response.check_answer == response.check_value
        )
        out.append(
            {
                "response_id": response.id,
                "participant_id": response.participant_id,
                "clip_id": response.clip_id,
                "created_at": response.created_at.isoformat(),
                "watched_s": response.watched_s,
                **{k: getattr(response, k) for k in (*BEHAVIOR_KEYS, *ATTENTION_KEYS)},
                "attention_check_value": response.check_value,
                "attention_check_answer": response.check_answer,
                "attention_check_passed": passed,
                "external_id": participant.external_id,
                "study_id": participant.study_id,
                "session_id": participant.session_id,
                "worker_id": participant.worker_id,
                "platform": participant.platform,
                "assignment_mode": participant.assignment_mode,
                "practice_played_to_end": None if practice is None else practice.played_to_end,
                "practice_watched_s": None if practice is None else practice.watched_s,
                "practice_at": None if practice is None else practice.created_at.isoformat(),
            }
        )
    return out


def neutralise_cell(value: Any) -> Any:
    """``value`` as a CSV cell that no spreadsheet runs: text starting with a formula trigger
    gets a leading ``'``; None becomes empty; numbers and other text are unchanged."""
    if value is None:
        return ""
    if isinstance(value, str) and value.startswith(FORMULA_TRIGGERS):
        return "'" + value
    return value


def responses_csv(rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    # CRLF (RFC 4180): the writer then also quotes a cell holding a lone CR, which with "\n" as
    # the terminator would break the row for readers.
    writer = csv.DictWriter(buffer, fieldnames=RESPONSE_COLUMNS, lineterminator="\r\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: neutralise_cell(v) for k, v in row.items()})
    return buffer.getvalue()


def clip_rows(session: Session, *, feature_set: str = "paper") -> list[dict[str, Any]]:
    """Every clip (active or not) with its response count; URLs are relative to the app root.

    ``features`` holds the keys of ``feature_set`` (null where undefined, or where the clip's
    manifest predates the extended set).
    """
    keys = FEATURE_SETS[feature_set]
    counts = dict(
        session.execute(
            select(ResponseRow.clip_id, func.count()).group_by(ResponseRow.clip_id)
        ).all()
    )
    clips = session.scalars(select(Clip).order_by(Clip.clip_id)).all()
    return [
        {
            "clip_id": c.clip_id,
            "vehicle_id": c.vehicle_id,
            "source": c.source,
            "location": c.location,
            "start_frame": c.start_frame,
            "end_frame": c.end_frame,
            "fps": c.fps,
            "duration_s": c.duration_s,
            "video_url": f"/media/clips/{c.clip_id}/video.mp4",
            "poster_url": f"/media/clips/{c.clip_id}/poster.png" if c.poster_path else None,
            "features": {k: c.features.get(k) for k in keys},
            "n_responses": int(counts.get(c.clip_id, 0)),
            "active": c.active,
        }
        for c in clips
    ]
