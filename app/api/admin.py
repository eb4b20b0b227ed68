"""Researcher JSON API (bearer ``TDBM_ADMIN_TOKEN``): response exports and the clip list."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import PlainTextResponse

from app.api.deps import AdminDep, SessionDep
from app.services.exports import clip_rows, response_rows, responses_csv

router = APIRouter(tags=["researcher"])


ADMIN_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "no admin token, a wrong one, or no live dashboard session"},
    429: {"description": "too many failed authentications from this client (Retry-After)"},
}


@router.get(
    "/responses",
    response_model=None,
    responses={
        200: {
            "description": "one row per response (JSON list, or CSV with format=csv)",
            "content": {
                "application/json": {"schema": {"type": "array", "items": {"type": "object"}}},
                "text/csv": {"schema": {"type": "string"}},
            },
        },
        **ADMIN_ERRORS,
    },
)
def get_responses(
    _admin: AdminDep,
    session: SessionDep,
    format: Literal["json", "csv"] = Query("json", description="json or csv"),
) -> list[dict[str, Any]] | PlainTextResponse:
    rows = response_rows(session)
    if format == "csv":
        return PlainTextResponse(
            responses_csv(rows),
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": 'attachment; filename="responses.csv"'},
        )
    return rows


@router.get("/clips", responses=ADMIN_ERRORS)
def get_clips(
    _admin: AdminDep,
    session: SessionDep,
    feature_set: Literal["paper", "extended"] = Query(
        "paper",
        description="'paper': the ten features; 'extended': also the extended set's keys "
        "(null where a clip's manifest did not carry them)",
    ),
) -> list[dict[str, Any]]:
    return clip_rows(session, feature_set=feature_set)
