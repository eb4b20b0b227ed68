"""Settings of the web app, read from the environment with the ``TDBM_`` prefix (DESIGN §8).

``get_settings()`` is cached so every request sees one object; tests build their own
:class:`Settings` and hand it to :func:`app.main.create_app` instead of touching the environment.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = [
    "DEFAULT_CONSENT_FILE",
    "DEFAULT_DATABASE_URL",
    "MIN_ADMIN_TOKEN_LENGTH",
    "Settings",
    "get_settings",
]

#: Shortest admin token accepted: a guessable token would undo every other protection of the
#: researcher routes (32 characters of ``secrets.token_urlsafe`` carry 192 bits).
MIN_ADMIN_TOKEN_LENGTH = 32

#: The embedded default: a SQLite file in the working directory.
DEFAULT_DATABASE_URL = "sqlite:///tdbm.db"

#: Study information and consent text shipped with the app; a researcher points
#: ``TDBM_CONSENT_FILE`` at their own copy (plain text, paragraphs separated by blank lines).
DEFAULT_CONSENT_FILE = Path(__file__).resolve().parent / "content" / "consent.txt"


class Settings(BaseSettings):
    """Every knob of the survey app. Environment variable = ``TDBM_`` + upper-case field name."""

    model_config = SettingsConfigDict(env_prefix="TDBM_", extra="ignore", frozen=True)

    database_url: str = Field(
        default=DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL; sqlite:///FILE (default) or postgresql+psycopg://...",
    )
    admin_token: SecretStr | None = Field(
        default=None, description="Researcher bearer token; required unless demo mode is on."
    )
    demo: bool = Field(default=False, description="Demo mode: generate and print an admin token.")
    clips_dir: Path | None = Field(
        default=None, description="Folder holding a renderer manifest.json, imported at start-up."
    )
    clips_per_participant: int = Field(default=10, ge=1, le=1000)
    completion_url: str | None = Field(
        default=None,
        description="Where to send participants at the end; '{code}' is replaced by the "
        "completion code, otherwise '?cc=CODE' is appended (Prolific's form).",
    )
    completion_code: str | None = Field(
        default=None,
        description="One study-wide completion code (Prolific style); by default each "
        "participant gets their own random code (MTurk style, verifiable per worker).",
    )
    attention_checks: int = Field(
        default=0, ge=0, description="Instructed-response items per participant (0 = none)."
    )
    consent_file: Path = Field(default=DEFAULT_CONSENT_FILE)
    study_title: str = "How do people judge drivers?"
    practice_clip_id: str | None = Field(
        default=None,
        description="Clip shown on the instructions page; default the first clip by id.",
    )
    assignment_hold_hours: float = Field(
        default=2.0,
        gt=0,
        description="An unrated assignment counts towards a clip's load for this long after "
        "its participant started [h]; abandoned sessions stop blocking clips after that.",
    )
    assignment_seed: int | None = Field(
        default=None,
        ge=0,
        le=2**63 - 1,
        description="Simulated studies and tests only: participant k's assignment seed and id "
        "derive from this and k (the k-th participant stored), so a study whose participants "
        "arrive one at a time is the same study on every run. Unset with real participants: "
        "their ids would be predictable.",
    )
    assignment_unanswered_minutes: float = Field(
        default=30.0,
        gt=0,
        description="A participant who has answered no clip this long after starting stops "
        "holding their clips at once [min] (a start that is never used blocks nothing for "
        "long); their answers still count when they come.",
    )
    # Clip assignment (docs/survey.md, "Adaptive assignment"). Balanced spreads ratings evenly;
    # adaptive spends them where they most sharpen the fitted map, and assumes its form.
    assignment: Literal["balanced", "adaptive"] = Field(
        default="balanced",
        description="How a new participant's clips are chosen: 'balanced' (lowest load) or "
        "'adaptive' (Bayesian D-optimal over the model's behaviour features, with the "
        "constraints below).",
    )
    adaptive_random_share: float = Field(
        default=0.3,
        ge=0.0,
        le=1.0,
        description="Adaptive: share of each participant's clips drawn uniformly at random.",
    )
    adaptive_min_per_clip: int = Field(
        default=2,
        ge=0,
        description="Adaptive: ratings every clip gets before the criterion chooses freely.",
    )
    adaptive_max_load_ratio: float = Field(
        default=2.5,
        ge=1.0,
        description="Adaptive: the criterion skips clips rated more than this multiple of the "
        "mean load.",
    )
    secure_cookies: bool = Field(
        default=True,
        description="Mark the researcher cookie Secure (participant cookies follow https).",
    )
    video_cache_seconds: int = Field(default=3600, ge=0)

    # Capacity and admission (docs/survey.md, "Under load"). Every request that may touch the
    # database holds one of `max_concurrent_requests` slots while its handler runs; the
    # database pool has as many connections, so a request holding a slot never waits for a
    # connection. Others queue for at most `queue_timeout_s`, then get 503 + Retry-After.
    max_concurrent_requests: int = Field(
        default=16, ge=1, le=1000, description="Requests inside the app at once, per process."
    )
    max_queued_requests: int = Field(
        default=1000, ge=0, description="Requests waiting for a slot before new ones get 503."
    )
    queue_timeout_s: float = Field(
        default=10.0, gt=0, description="Longest wait for a slot before a 503 [s]."
    )
    retry_after_s: int = Field(default=2, ge=1, description="Retry-After of a 503 [s].")
    heavy_workers: int = Field(
        default=1,
        ge=1,
        le=64,
        description="Processes for CPU-heavy requests (refits, large planner batches), per "
        "app process; at most this many run at once.",
    )
    heavy_queue: int = Field(
        default=4, ge=0, description="Heavy requests waiting for a process before a 503."
    )
    heavy_timeout_s: float = Field(
        default=120.0, gt=0, description="Longest run of one heavy request before a 503 [s]."
    )
    max_body_bytes: int = Field(
        default=64_000,
        ge=1024,
        description="Largest request body of every route but the planner [bytes].",
    )
    planner_max_body_bytes: int = Field(
        default=16_000_000,
        ge=1024,
        description="Largest body of POST /api/v1/planner/evaluate [bytes].",
    )
    header_timeout_s: float = Field(
        default=10.0, gt=0, description="Time a client has to send a request's headers [s]."
    )
    body_timeout_s: float = Field(
        default=30.0, gt=0, description="Time a client has to send a request's body [s]."
    )
    auth_failures_limit: str = Field(
        default="10/minute",
        description="Wrong admin tokens and logins allowed per client address (the `limits` "
        "library's notation); over it every researcher request of that address gets 429 "
        "until the window has passed.",
    )
    participant_failures_limit: str = Field(
        default="10/minute",
        description="Unknown participant tokens allowed per client address and participant "
        "id; over it that id gets 429 from that address until the window has passed.",
    )
    create_limit: str = Field(
        default="120/minute",
        description="Participants created per client address (API and consent form); over "
        "it the address gets 429 until the window has passed.",
    )
    public_origin: str | None = Field(
        default=None,
        description="https://host[:port] the study is served at, when a proxy rewrites Host; "
        "state-changing browser requests from any other Origin are refused.",
    )

    @field_validator("admin_token", mode="before")
    @classmethod
    def _empty_token_is_none(cls, value: object) -> object:
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @field_validator(
        "completion_url", "completion_code", "practice_clip_id", "public_origin", mode="before"
    )
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings from the environment (cached; ``get_settings.cache_clear()``)."""
    return Settings()
