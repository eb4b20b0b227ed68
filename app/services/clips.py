"""Clips enter the database from a renderer manifest (``DIR/manifest.json``, DESIGN §5.4).

Import is one transaction: either every clip of the manifest is stored or none is, and a bad
entry gives a :class:`ManifestError` naming the file, the clip and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session

from analysis.errors import ManifestError
from app.db import begin_write
from app.models import Clip, ResponseRow, utcnow
from app.schemas.clips import Manifest

__all__ = ["ImportReport", "ManifestError", "import_manifest", "load_manifest"]

IMPORT_LOCK_KEY = 0x7D_B0_C1_1B


@dataclass(frozen=True)
class ImportReport:
    manifest: Path
    added: int
    updated: int
    unchanged: int
    deactivated: int

    @property
    def total(self) -> int:
        return self.added + self.updated + self.unchanged


def _format_errors(path: Path, raw: dict[str, Any], exc: ValidationError) -> str:
    lines = []
    for error in exc.errors():
        loc = list(error["loc"])
        where = ".".join(str(p) for p in loc)
        if len(loc) >= 2 and loc[0] == "clips" and isinstance(loc[1], int):
            clips = raw.get("clips") or []
            clip_id = clips[loc[1]].get("clip_id") if loc[1] < len(clips) else None
            where = f"clips[{loc[1]}] ({clip_id!r})" + "".join(f".{p}" for p in loc[2:])
        lines.append(f"{where}: {error['msg']}")
    return f"{path}: invalid manifest:\n  " + "\n  ".join(lines)


def _manifest_file(path: Path) -> Path:
    """The manifest a path names: the path itself, or a folder's ``manifest.json``."""
    path = Path(path)
    return path / "manifest.json" if path.is_dir() else path


def load_manifest(path: Path) -> Manifest:
    """Read and validate ``manifest.json`` (a folder is taken to mean its manifest.json)."""
    path = _manifest_file(path)
    if not path.is_file():
        raise ManifestError(f"{path}: no such manifest file")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: not readable JSON: {exc}") from exc
    if not isinstance(raw, dict):
        raise ManifestError(f"{path}: top level must be a JSON object")
    try:
        manifest = Manifest.model_validate(raw)
    except ValidationError as exc:
        raise ManifestError(_format_errors(path, raw, exc)) from None
    if manifest.schema_version != 1:
        raise ManifestError(
            f"{path}: schema_version {manifest.schema_version} is not supported (1)"
        )
    seen: set[str] = set()
    for i, clip in enumerate(manifest.clips):
        if clip.clip_id in seen:
            raise ManifestError(f"{path}: clips[{i}]: clip_id {clip.clip_id!r} appears twice")
        seen.add(clip.clip_id)
        if clip.end_frame < clip.start_frame:
            raise ManifestError(
                f"{path}: clips[{i}] ({clip.clip_id!r}).end_frame: before start_frame"
            )
    return manifest


def _inside(folder: Path, relative: str, *, where: str) -> Path:
    """``folder/relative`` resolved, refusing anything that escapes ``folder`` or is missing."""
    candidate = (folder / relative).resolve()
    if not candidate.is_relative_to(folder):
        raise ManifestError(f"{where}: {relative!r} points outside the manifest's folder {folder}")
    if not candidate.is_file():
        raise ManifestError(f"{where}: file {candidate} does not exist")
    return candidate


def import_manifest(session: Session, manifest_path: Path) -> ImportReport:
    """Insert or update every clip of a manifest; clips it no longer lists become inactive.

    A clip that already has responses keeps its identity: if the manifest changes its window
    or features, the import is refused (give the new clip a new ``clip_id``), because existing
    ratings describe the old seconds.
    """
    manifest_path = _manifest_file(manifest_path)
    manifest = load_manifest(manifest_path)
    manifest_path = manifest_path.resolve()
    # Resolve and check every file first, so a bad entry stops the import before any write.
    planned = _planned_rows(manifest, manifest_path)
    begin_write(session)
    if session.get_bind().dialect.name == "postgresql":
        # Several uvicorn workers import TDBM_CLIPS_DIR at start-up at the same time: queue
        # them, so the second finds the clips present instead of failing on their keys.
        session.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": IMPORT_LOCK_KEY})
    added, updated, unchanged = _store(session, planned)
    deactivated = _deactivate_unlisted(session, manifest_path, {cid for cid, _, _ in planned})
    session.commit()
    return ImportReport(manifest_path, added, updated, unchanged, deactivated)


#: Values that make a clip what its ratings describe: changing one under stored responses is
#: refused (a new clip_id is a new clip).
_IDENTITY = frozenset({"vehicle_id", "source", "start_frame", "end_frame", "features"})


def _planned_rows(manifest: Manifest, manifest_path: Path) -> list[tuple[str, str, dict[str, Any]]]:
    """(clip id, where for messages, column values) of every clip, its files checked to lie in
    the manifest's folder."""
    folder = manifest_path.parent
    planned: list[tuple[str, str, dict[str, Any]]] = []
    for i, entry in enumerate(manifest.clips):
        where = f"{manifest_path}: clips[{i}] ({entry.clip_id!r})"
        values: dict[str, Any] = {
            "vehicle_id": entry.vehicle_id,
            "source": entry.source,
            "source_sha256": entry.source_sha256,
            "location": entry.location,
            "start_frame": entry.start_frame,
            "end_frame": entry.end_frame,
            "fps": entry.fps,
            "width": entry.width,
            "height": entry.height,
            "duration_s": entry.duration_s,
            "video_path": str(_inside(folder, entry.video, where=f"{where}.video")),
            "poster_path": (
                str(_inside(folder, entry.poster, where=f"{where}.poster"))
                if entry.poster
                else None
            ),
            "features": entry.features,
            "manifest_path": str(manifest_path),
            "renderer": manifest.renderer,
            "active": True,
        }
        planned.append((entry.clip_id, where, values))
    return planned


def _store(
    session: Session, planned: list[tuple[str, str, dict[str, Any]]]
) -> tuple[int, int, int]:
    """Add or update the planned clips; (added, updated, unchanged). Rolls back and raises
    :class:`ManifestError` when a rated clip's identity would change."""
    rated = dict(
        session.execute(
            select(ResponseRow.clip_id, func.count()).group_by(ResponseRow.clip_id)
        ).all()
    )
    added = updated = unchanged = 0
    for clip_id, where, values in planned:
        clip = session.get(Clip, clip_id)
        if clip is None:
            session.add(Clip(clip_id=clip_id, **values))
            added += 1
            continue
        changed = {k for k, v in values.items() if getattr(clip, k) != v}
        if not changed:
            unchanged += 1
            continue
        identity = changed & _IDENTITY
        if identity and rated.get(clip_id):
            session.rollback()
            raise ManifestError(
                f"{where}: this clip already has {rated[clip_id]} responses and the "
                f"manifest changes its {sorted(identity)}; render it under a new clip_id"
            )
        for key in changed:
            setattr(clip, key, values[key])
        clip.imported_at = utcnow()  # what depends on a clip's values sees they changed
        updated += 1
    return added, updated, unchanged


def _deactivate_unlisted(session: Session, manifest_path: Path, listed: set[str]) -> int:
    """Mark inactive the clips this manifest imported before but no longer lists; how many."""
    stale = session.scalars(
        select(Clip).where(
            Clip.manifest_path == str(manifest_path),
            Clip.active.is_(True),
            Clip.clip_id.not_in(listed) if listed else Clip.clip_id.is_not(None),
        )
    ).all()
    for clip in stale:
        clip.active = False
    return len(stale)
