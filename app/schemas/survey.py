"""Request and response bodies of the survey API (DESIGN §10), apart from the ORM tables.

Unknown keys are refused (``extra="forbid"``) and ratings are integers in JSON Schema's sense
(``3`` and ``3.0``, never ``2.5``, ``"2"`` or ``true``), so a typo, a missing key or a wrong
type is a 422 whose ``loc`` names the field; so is a text field holding a control character
(app.text).
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from analysis.keys import ATTENTION_KEYS, ATTENTION_RANGE, BEHAVIOR_KEYS, BEHAVIOR_RANGE
from app.text import SafeText

__all__ = [
    "AttentionCheckOut",
    "AttentionRatings",
    "BehaviorRatings",
    "JsonInt",
    "NextClipOut",
    "ParticipantCreated",
    "ParticipantIn",
    "ParticipantStatus",
    "PlaybackEventIn",
    "ResponseCreated",
    "ResponseIn",
]


def _integral(value: Any) -> Any:
    # JSON Schema's "integer" is any number without a fractional part (3.0 is 3); strict
    # validation then refuses 2.5, "2" and true.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


JsonInt = Annotated[int, BeforeValidator(_integral), Field(strict=True)]
Agreement = Annotated[JsonInt, Field(ge=BEHAVIOR_RANGE[0], le=BEHAVIOR_RANGE[1])]
Attention = Annotated[JsonInt, Field(ge=ATTENTION_RANGE[0], le=ATTENTION_RANGE[1])]
PlatformId = Annotated[SafeText | None, Field(max_length=200)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class BehaviorRatings(_Strict):
    """Agreement with "The driver of the red car is <adjective>", −3 (Strongly disagree) … 3."""

    aggressive: Agreement
    reckless: Agreement
    threatening: Agreement
    careful: Agreement
    cautious: Agreement
    timid: Agreement


class AttentionRatings(_Strict):
    """Attention the rater would pay to the red car, −2 (Not at all) … 2 (A lot)."""

    following: Attention
    preceding: Attention
    adjacent: Attention
    far: Attention


assert tuple(BehaviorRatings.model_fields) == BEHAVIOR_KEYS
assert tuple(AttentionRatings.model_fields) == ATTENTION_KEYS


class ParticipantIn(_Strict):
    external_id: PlatformId = Field(None, description="PROLIFIC_PID (or another panel's id)")
    study_id: PlatformId = None
    session_id: PlatformId = None
    worker_id: PlatformId = Field(None, description="MTurk workerId")
    assignment_id: PlatformId = Field(None, description="MTurk assignmentId")
    hit_id: PlatformId = Field(None, description="MTurk hitId")


class ParticipantCreated(BaseModel):
    participant_id: str
    token: str
    clips_total: int


class ParticipantStatus(BaseModel):
    participant_id: str
    completed: bool
    completion_code: str | None
    rated: int
    total: int


class AttentionCheckOut(BaseModel):
    """An instructed-response item shown with this clip (answer it in ``attention_check``)."""

    prompt: str
    instructed_label: str
    instructed_value: int


class NextClipOut(BaseModel):
    clip_id: str
    index: int
    total: int
    video_url: str
    poster_url: str | None
    duration_s: float
    attention_check: AttentionCheckOut | None = None


class ResponseIn(_Strict):
    participant_id: SafeText = Field(min_length=1, max_length=32)
    clip_id: SafeText = Field(min_length=1, max_length=200)
    behavior: BehaviorRatings
    attention: AttentionRatings
    watched_s: float = Field(ge=0, le=86_400, allow_inf_nan=False, description="[s]")
    attention_check: Agreement | None = Field(
        None, description="Answer to the page's instructed-response item, −3…3, if it had one"
    )


class ResponseCreated(BaseModel):
    response_id: int


class PlaybackEventIn(_Strict):
    clip_id: SafeText | None = Field(None, max_length=200)
    kind: str = Field(min_length=1, max_length=32, pattern=r"^[a-z_]+$")
    detail: SafeText | None = Field(None, max_length=2000)
