"""The clip manifest ``DIR/manifest.json``: build, validate against the committed schema, write.

The format is the contract of DESIGN §5.4; ``renderer/manifest.schema.json`` states
it as a JSON Schema, and every manifest is validated against it before it is written.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import jsonschema

from analysis.errors import ManifestError
from analysis.keys import FEATURE_KEYS, FEATURE_SETS

__all__ = [
    "MANIFEST_NAME",
    "SCHEMA_PATH",
    "ManifestError",
    "atomic_write_bytes",
    "features_json",
    "file_sha256",
    "load_schema",
    "read_manifest",
    "validate_manifest",
    "write_manifest",
]

MANIFEST_NAME = "manifest.json"
SCHEMA_PATH = Path(__file__).with_name("manifest.schema.json")


@lru_cache(maxsize=1)
def load_schema() -> dict[str, Any]:
    return json.loads(SCHEMA_PATH.read_text())


def validate_manifest(manifest: Mapping[str, Any]) -> None:
    """Raise :class:`ManifestError` naming the first field that breaks the schema."""
    validator = jsonschema.Draft202012Validator(
        load_schema(), format_checker=jsonschema.Draft202012Validator.FORMAT_CHECKER
    )
    errors = sorted(validator.iter_errors(manifest), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        where = "/".join(str(p) for p in e.absolute_path) or "(top level)"
        raise ManifestError(f"manifest field {where}: {e.message}")


def features_json(row: Mapping[str, Any]) -> dict[str, float | None]:
    """The features of one row as JSON values: float, or null where NaN.

    The paper's ten are required; the extended set's keys are written when the row has them
    (the renderer computes the extended set, so a study can be fitted on either set).
    """
    out: dict[str, float | None] = {}
    for k in FEATURE_SETS["extended"]:
        if k not in row and k not in FEATURE_KEYS:
            continue
        v = row[k]
        out[k] = None if v is None or not math.isfinite(float(v)) else float(v)
    return out


def file_sha256(path: Path) -> str | None:
    """Hex sha256 of a file's bytes; None when ``path`` is not a file (an in-memory table)."""
    if not path.is_file():
        return None
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary sibling and rename it onto ``path``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_manifest(path: Path, manifest: Mapping[str, Any]) -> Path:
    """Validate and atomically write a manifest; returns ``path``."""
    validate_manifest(manifest)
    atomic_write_bytes(path, (json.dumps(manifest, indent=2, allow_nan=False) + "\n").encode())
    return path


def read_manifest(path: Path) -> dict[str, Any] | None:
    """The manifest at ``path``, or None when there is none or it is unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
