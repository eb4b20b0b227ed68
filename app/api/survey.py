"""Participant JSON API (DESIGN §10): the same flow as the HTML pages, for programs.

The routes are ``async def`` and reach the database through one :func:`app.api.deps.in_session`
call each: authentication and the service call share one session, closed before the route
builds its response, so a request never holds a connection while FastAPI validates or sends
the response (requests holding connections while waiting for the thread pool, and the pool
full of requests waiting for connections, would wait on each other for good).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from analysis.errors import UnknownTokenError, WrongParticipantError
from app.api.deps import (
    SettingsDep,
    check_creation_allowed,
    in_session,
    participant_token,
    unknown_participant,
)
from app.models import Participant
from app.schemas.survey import (
    AttentionCheckOut,
    NextClipOut,
    ParticipantCreated,
    ParticipantIn,
    ParticipantStatus,
    PlaybackEventIn,
    ResponseCreated,
    ResponseIn,
)
from app.services import participants, responses
from app.services.participants import NextClip
from app.services.questions import attention_check_prompt, label_of

router = APIRouter(tags=["survey"])

ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "no participant token, or an unknown or revoked one"},
    403: {"description": "the token belongs to another participant"},
    429: {"description": "too many failed authentications from this client (Retry-After)"},
}


def next_clip_payload(found: NextClip) -> NextClipOut:
    clip, check = found.clip, found.assignment.check_value
    return NextClipOut(
        clip_id=clip.clip_id,
        index=found.index,
        total=found.total,
        video_url=f"/media/clips/{clip.clip_id}/video.mp4",
        poster_url=f"/media/clips/{clip.clip_id}/poster.png" if clip.poster_path else None,
        duration_s=clip.duration_s,
        attention_check=None
        if check is None
        else AttentionCheckOut(
            prompt=attention_check_prompt(check),
            instructed_label=label_of(check),
            instructed_value=check,
        ),
    )


def _participant(session: Session, token: str, participant_id: str | None) -> Participant:
    participant = participants.authenticate(session, token)
    if participant is None:
        raise UnknownTokenError("unknown or revoked participant token")
    if participant_id is not None and participant_id != participant.id:
        raise WrongParticipantError(
            f"the bearer token belongs to another participant than {participant_id!r}"
        )
    return participant


async def _as_participant(request: Request, work: Any, participant_id: str | None, *args: Any):  # type: ignore[no-untyped-def]
    """Run ``work(session, participant, *args)`` for the token's participant (401/403)."""
    token = participant_token(request)

    def run(session: Session) -> Any:
        return work(session, _participant(session, token, participant_id), *args)

    try:
        return await in_session(request, run)
    except UnknownTokenError:  # counted as a failed authentication (app.api.deps)
        raise unknown_participant(request, token) from None


def _start_or_resume(
    session: Session, settings: Any, fields: dict[str, Any], user_agent: str | None
) -> tuple[ParticipantCreated, bool]:
    """The participant of this platform attempt with a fresh token (resumed), or a new one."""
    found = participants.find_resumable(
        session,
        **{k: fields[k] for k in ("external_id", "session_id", "study_id", "worker_id")},
        assignment_id=fields["assignment_id"],
    )
    if found is not None:
        token = participants.reissue_token(session, found)
        _, total = participants.participant_progress(session, found)
        return ParticipantCreated(participant_id=found.id, token=token, clips_total=total), False
    started = participants.create_participant(
        session, settings, platform="api", user_agent=user_agent, **fields
    )
    created = ParticipantCreated(
        participant_id=started.participant.id, token=started.token, clips_total=started.clips_total
    )
    return created, True


@router.post(
    "/participants",
    status_code=201,
    response_model=ParticipantCreated,
    responses={
        200: {
            "description": "resumed: this external_id + session_id (or worker_id + "
            "assignment_id) has started already; a new token replaces the old one",
            "model": ParticipantCreated,
        },
        409: {
            "description": "this external_id (or worker_id) has started already, and the "
            "request does not carry that attempt's session_id (assignment_id)"
        },
        429: {"description": "too many participants created from this client (Retry-After)"},
        503: {"description": "no clips imported yet, or the server is busy (Retry-After)"},
    },
)
async def create_participant(
    request: Request, settings: SettingsDep, body: ParticipantIn | None = None
) -> JSONResponse:
    fields = (body or ParticipantIn()).model_dump()
    user_agent = request.headers.get("user-agent")
    check_creation_allowed(request)
    # Not retried on a lost connection: the first attempt may have committed.
    out, created = await in_session(
        request, _start_or_resume, settings, fields, user_agent, _retry=False
    )
    return JSONResponse(out.model_dump(), status_code=201 if created else 200)


@router.get("/participants/{participant_id}", response_model=ParticipantStatus, responses=ERRORS)
async def participant_status(participant_id: str, request: Request) -> ParticipantStatus:
    def run(session: Session, participant: Participant) -> ParticipantStatus:
        rated, total = participants.participant_progress(session, participant)
        completed = rated >= total
        return ParticipantStatus(
            participant_id=participant.id,
            completed=completed,
            completion_code=participant.completion_code if completed else None,
            rated=rated,
            total=total,
        )

    return await _as_participant(request, run, participant_id)


@router.get(
    "/participants/{participant_id}/next",
    response_model=NextClipOut,
    responses={204: {"description": "every assigned clip is rated"}, **ERRORS},
)
async def participant_next(participant_id: str, request: Request) -> NextClipOut | Response:
    def run(session: Session, participant: Participant) -> NextClipOut | None:
        found = participants.next_clip(session, participant)
        return None if found is None else next_clip_payload(found)

    payload = await _as_participant(request, run, participant_id)
    return Response(status_code=204) if payload is None else payload


@router.post(
    "/responses",
    status_code=201,
    response_model=ResponseCreated,
    responses={
        200: {"description": "the same body was already stored; same response_id"},
        403: {"description": "clip not assigned to this participant, or another's id"},
        409: {"description": "a different response for this clip is already stored"},
        401: ERRORS[401],
        429: ERRORS[429],
    },
)
async def post_response(body: ResponseIn, request: Request) -> JSONResponse:
    # The hottest route: the token is checked inside the submission's own locked read
    # (app.services.responses.submit_response), not in a transaction of its own.
    token = participant_token(request)
    try:
        response_id, created = await in_session(
            request,
            responses.submit_response,
            body,
            participant_id=token.partition(".")[0],
            token=token,
        )
    except UnknownTokenError:
        raise unknown_participant(request, token) from None
    return JSONResponse({"response_id": response_id}, status_code=201 if created else 200)


@router.post(
    "/participants/{participant_id}/events",
    status_code=201,
    responses=ERRORS,
)
async def post_playback_event(
    participant_id: str, body: PlaybackEventIn, request: Request
) -> dict[str, int | None]:
    def run(session: Session, participant: Participant) -> int | None:
        event = responses.log_playback_event(
            session, participant, clip_id=body.clip_id, kind=body.kind, detail=body.detail
        )
        return event.id if event is not None else None

    return {"event_id": await _as_participant(request, run, participant_id)}
