"""Clip videos and posters, looked up by clip id (never by a path from the URL).

Paths come from the database, where the import already checked they lie inside the manifest's
folder, so a URL cannot reach any other file. Starlette's FileResponse answers byte ranges
(206 + Content-Range, multipart for several ranges, 416 outside the file), which Safari needs
to play MP4 at all and every browser uses to seek.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse

from app.api.deps import SessionDep
from app.models import Clip
from app.services.clips import CLIP_ID_PATTERN

router = APIRouter(tags=["media"])


def _file(session: SessionDep, clip_id: str, attr: str) -> Path:
    clip = session.get(Clip, clip_id)
    path = getattr(clip, attr) if clip is not None else None
    # End the read transaction before the (possibly long) file stream starts: on SQLite an
    # open transaction holds the write lock (app.db).
    session.rollback()
    if path is None or not Path(path).is_file():
        raise HTTPException(404, detail=f"no {attr.split('_')[0]} for clip {clip_id!r}")
    return Path(path)


def _cache_headers(request: Request) -> dict[str, str]:
    seconds = request.app.state.settings.video_cache_seconds
    return {"Cache-Control": f"public, max-age={seconds}"}


@router.get("/media/clips/{clip_id}/video.mp4", name="clip_video")
def clip_video(clip_id: str, request: Request, session: SessionDep) -> FileResponse:
    if not _valid(clip_id):
        raise HTTPException(404, detail=f"no video for clip {clip_id!r}")
    return FileResponse(
        _file(session, clip_id, "video_path"),
        media_type="video/mp4",
        headers=_cache_headers(request),
    )


@router.get("/media/clips/{clip_id}/poster.png", name="clip_poster")
def clip_poster(clip_id: str, request: Request, session: SessionDep) -> FileResponse:
    if not _valid(clip_id):
        raise HTTPException(404, detail=f"no poster for clip {clip_id!r}")
    return FileResponse(
        _file(session, clip_id, "poster_path"),
        media_type="image/png",
        headers=_cache_headers(request),
    )


def _valid(clip_id: str) -> bool:
    import re

    return re.fullmatch(CLIP_ID_PATTERN, clip_id) is not None
