"""The renderer's clip manifest (``DIR/manifest.json``, DESIGN §5.4) as the app reads it.

Unknown keys are kept (``extra="allow"``: a newer renderer may add some); what the survey needs
is checked here, and :func:`app.services.clips.load_manifest` turns a failure into a
:class:`~analysis.errors.ManifestError` naming the file, the clip and the field.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from analysis.errors import ManifestError
from analysis.keys import FEATURE_KEYS, FEATURE_SETS

__all__ = ["CLIP_ID_PATTERN", "Manifest", "ManifestClip"]

#: Clip ids become URL segments and file names: keep them to a safe alphabet.
CLIP_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$"


class ManifestClip(BaseModel):
    model_config = ConfigDict(extra="allow")

    clip_id: str = Field(pattern=CLIP_ID_PATTERN)
    video: str = Field(min_length=1)
    poster: str | None = None
    source: str
    source_sha256: str | None = None
    location: str | None = None
    vehicle_id: int
    start_frame: int
    end_frame: int
    fps: float = Field(gt=0)
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    duration_s: float = Field(gt=0, allow_inf_nan=False)
    features: dict[str, float | None]

    @field_validator("features")
    @classmethod
    def _ten_keys(cls, value: dict[str, float | None]) -> dict[str, float | None]:
        # The paper's ten are required; the extended set's keys are kept when present.
        extended = FEATURE_SETS["extended"]
        missing = [k for k in FEATURE_KEYS if k not in value]
        unknown = [k for k in value if k not in extended]
        if missing or unknown:
            raise ManifestError(
                f"needs the ten feature keys (and optionally the extended set's); missing "
                f"{missing}, unknown {unknown}"
            )
        bad = [k for k, v in value.items() if v is not None and not math.isfinite(v)]
        if bad:
            raise ManifestError(f"non-finite values for {bad} (write null where undefined)")
        return {k: value[k] for k in extended if k in value}


class Manifest(BaseModel):
    model_config = ConfigDict(extra="allow")

    schema_version: int
    renderer: dict[str, Any] | None = None
    clips: list[ManifestClip]
