"""Settings of the web app, read from the environment with the ``TDBM_`` prefix (DESIGN §8).

``get_settings()`` is cached so every request sees one object; tests build their own
:class:`Settings` and hand it to :func:`app.main.create_app` instead of touching the environment.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["DEFAULT_CONSENT_FILE", "DEFAULT_DATABASE_URL", "Settings", "get_settings"]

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
    secure_cookies: bool = Field(
        default=True,
        description="Mark the researcher cookie Secure (participant cookies follow https).",
    )
    video_cache_seconds: int = Field(default=3600, ge=0)

    @field_validator("admin_token", mode="before")
    @classmethod
    def _empty_token_is_none(cls, value: object) -> object:
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @field_validator("completion_url", "completion_code", "practice_clip_id", mode="before")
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
