"""Clip videos and posters, looked up by clip id (never by a path from the URL).

Paths come from the database, where the import already checked they lie inside the manifest's
folder, so a URL cannot reach any other file. Starlette's FileResponse answers byte ranges
(206 + Content-Range, multipart for several ranges, 416 outside the file), which Safari needs
to play MP4 at all and every browser uses to seek.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse, Response

from app.api.deps import SessionDep
from app.models import Clip
from app.schemas.clips import CLIP_ID_PATTERN

router = APIRouter(tags=["media"])


def _media_responses(media_type: str) -> dict[int | str, dict[str, Any]]:
    return {
        200: {"content": {media_type: {}}, "description": "the whole file"},
        206: {"content": {media_type: {}}, "description": "the requested byte range(s)"},
        304: {"description": "not modified (If-None-Match / If-Modified-Since)"},
        404: {"description": "no such clip, or its file is missing"},
        416: {"description": "the byte range lies outside the file"},
    }


def _file(session: SessionDep, clip_id: str, attr: str) -> Path:
    clip = session.get(Clip, clip_id)
    path = getattr(clip, attr) if clip is not None else None
    # End the read transaction before the (possibly long) file stream starts: on SQLite an
    # open transaction holds the write lock (app.db).
    session.rollback()
    if path is None or not Path(path).is_file():
        raise HTTPException(404, detail=f"no {attr.split('_')[0]} for clip {clip_id!r}")
    return Path(path)


def _unless_not_modified(request: Request, response: FileResponse) -> Response:
    """304 when the browser's cached copy is current (``If-None-Match`` names the ETag):
    FileResponse sends whole files and ranges, but never a 304 by itself. (It needs the
    ``stat_result`` given up front to know its ETag before it is sent.)"""
    wanted = request.headers.get("if-none-match")
    etag = response.headers.get("etag")
    if wanted and etag:
        tags = {t.strip().removeprefix("W/") for t in wanted.split(",")}
        if etag in tags or "*" in tags:
            keep = ("etag", "cache-control", "last-modified")
            return Response(status_code=304, headers={k: response.headers[k] for k in keep})
    return response


def _cache_headers(request: Request) -> dict[str, str]:
    seconds = request.app.state.settings.video_cache_seconds
    return {"Cache-Control": f"public, max-age={seconds}"}


def _serve(request: Request, session: Any, clip_id: str, attr: str, media_type: str) -> Response:
    """The clip's file (whole, ranges, or 304), looked up by id; 404 for a bad or unknown id."""
    if not _valid(clip_id):
        raise HTTPException(404, detail=f"no {attr.split('_')[0]} for clip {clip_id!r}")
    path = _file(session, clip_id, attr)
    response = FileResponse(
        path, media_type=media_type, headers=_cache_headers(request), stat_result=path.stat()
    )
    return _unless_not_modified(request, response)


@router.get(
    "/media/clips/{clip_id}/video.mp4",
    name="clip_video",
    response_class=FileResponse,
    responses=_media_responses("video/mp4"),
)
def clip_video(clip_id: str, request: Request, session: SessionDep) -> Response:
    return _serve(request, session, clip_id, "video_path", "video/mp4")


@router.get(
    "/media/clips/{clip_id}/poster.png",
    name="clip_poster",
    response_class=FileResponse,
    responses=_media_responses("image/png"),
)
def clip_poster(clip_id: str, request: Request, session: SessionDep) -> Response:
    return _serve(request, session, clip_id, "poster_path", "image/png")


def _valid(clip_id: str) -> bool:
    import re

    return re.fullmatch(CLIP_ID_PATTERN, clip_id) is not None
