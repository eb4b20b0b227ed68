"""Participant JSON API (DESIGN §10): the same flow as the HTML pages, for programs."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response, status
from fastapi.responses import JSONResponse

from app.api.deps import ParticipantDep, SessionDep, SettingsDep
from app.schemas import (
    AttentionCheckOut,
    NextClipOut,
    ParticipantCreated,
    ParticipantIn,
    ParticipantStatus,
    PlaybackEventIn,
    ResponseCreated,
    ResponseIn,
)
from app.services import survey
from app.services.questions import attention_check_prompt, label_of
from app.services.survey import NextClip

router = APIRouter(tags=["survey"])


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


def _own(participant_id: str, participant: survey.Participant) -> None:
    if participant_id != participant.id:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            detail=f"the bearer token belongs to another participant than {participant_id!r}",
        )


@router.post("/participants", status_code=201, response_model=ParticipantCreated)
def create_participant(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    body: ParticipantIn | None = None,
) -> ParticipantCreated:
    body = body or ParticipantIn()
    participant, token = survey.create_participant(
        session,
        settings,
        platform="api",
        user_agent=request.headers.get("user-agent"),
        **body.model_dump(),
    )
    _, total = survey.participant_progress(session, participant)
    return ParticipantCreated(participant_id=participant.id, token=token, clips_total=total)


@router.get("/participants/{participant_id}", response_model=ParticipantStatus)
def participant_status(
    participant_id: str, participant: ParticipantDep, session: SessionDep
) -> ParticipantStatus:
    _own(participant_id, participant)
    rated, total = survey.participant_progress(session, participant)
    completed = rated >= total
    return ParticipantStatus(
        participant_id=participant.id,
        completed=completed,
        completion_code=participant.completion_code if completed else None,
        rated=rated,
        total=total,
    )


@router.get(
    "/participants/{participant_id}/next",
    response_model=NextClipOut,
    responses={204: {"description": "every assigned clip is rated"}},
)
def participant_next(
    participant_id: str, participant: ParticipantDep, session: SessionDep
) -> NextClipOut | Response:
    _own(participant_id, participant)
    found = survey.next_clip(session, participant)
    if found is None:
        return Response(status_code=204)
    return next_clip_payload(found)


@router.post(
    "/responses",
    status_code=201,
    response_model=ResponseCreated,
    responses={
        200: {"description": "the same body was already stored; same response_id"},
        403: {"description": "clip not assigned to this participant"},
        409: {"description": "a different response for this clip is already stored"},
    },
)
def post_response(
    body: ResponseIn, participant: ParticipantDep, session: SessionDep
) -> JSONResponse:
    row, created = survey.submit_response(session, participant, body)
    return JSONResponse({"response_id": row.id}, status_code=201 if created else 200)


@router.post("/participants/{participant_id}/events", status_code=201)
def post_playback_event(
    participant_id: str, body: PlaybackEventIn, participant: ParticipantDep, session: SessionDep
) -> dict[str, int | None]:
    _own(participant_id, participant)
    event = survey.log_playback_event(
        session, participant, clip_id=body.clip_id, kind=body.kind, detail=body.detail
    )
    return {"event_id": event.id if event is not None else None}
