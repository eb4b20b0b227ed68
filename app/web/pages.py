"""Participant pages: consent, start (platform ids), instructions with a practice clip, clip
pages, completion. Server-rendered; the video gate needs JavaScript and the page says so.

A participant is identified by an HttpOnly cookie holding their token. Reloading any page, or
coming back with the platform's full link (Prolific's ``SESSION_ID`` or MTurk's
``assignmentId`` beside the participant's id), resumes at the first unrated clip. A link with
only a ``PROLIFIC_PID`` (or ``workerId``) that has already started starts nothing and revokes
nothing: it shows a page explaining how to resume (app.services.participants.find_resumable).
"""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import quote, urlencode, urlsplit, urlunsplit

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    RedirectResponse,
    Response,
)
from pydantic import ValidationError
from sqlalchemy import select

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.api.deps import SessionDep, SettingsDep, check_creation_allowed, form_data
from app.api.errors import validation_detail
from app.db import REPO_DIR, begin_write
from app.models import Clip, Participant
from app.schemas.survey import PlaybackEventIn, ResponseIn
from app.services import participants, practice, responses
from app.services.questions import (
    AGREEMENT_SCALE,
    ATTENTION_PROMPTS,
    ATTENTION_SCALE,
    BEHAVIOR_PROMPTS,
    attention_check_prompt,
)
from app.settings import Settings
from app.web.render import render_plain_text, templates

router = APIRouter(include_in_schema=False)

PARTICIPANT_COOKIE = "tdbm_participant"
COOKIE_MAX_AGE_S = 14 * 24 * 3600

#: Query parameters Prolific and MTurk append to the study link → participant columns.
PLATFORM_PARAMS = {
    "PROLIFIC_PID": "external_id",
    "STUDY_ID": "study_id",
    "SESSION_ID": "session_id",
    "workerId": "worker_id",
    "assignmentId": "assignment_id",
    "hitId": "hit_id",
}
MTURK_PREVIEW = "ASSIGNMENT_ID_NOT_AVAILABLE"


def _redirect(url: str) -> RedirectResponse:
    return RedirectResponse(url, status_code=303)


def _page(request: Request, name: str, status_code: int = 200, **context: Any) -> HTMLResponse:
    settings: Settings = request.app.state.settings
    context.setdefault("study_title", settings.study_title)
    return templates.TemplateResponse(request, name, context, status_code=status_code)


def _set_participant_cookie(request: Request, response: Response, token: str) -> None:
    response.set_cookie(
        PARTICIPANT_COOKIE,
        token,
        max_age=COOKIE_MAX_AGE_S,
        httponly=True,
        samesite="lax",
        secure=request.url.scheme == "https",
        path="/",
    )


def current_participant(request: Request, session: SessionDep) -> Participant | None:
    return participants.authenticate(session, request.cookies.get(PARTICIPANT_COOKIE))


def _platform_ids(ids: dict[str, str]) -> dict[str, str | None]:
    """The participant columns of the platform parameters (PLATFORM_PARAMS)."""
    return {column: ids.get(param) for param, column in PLATFORM_PARAMS.items()}


def _resume_help(request: Request, ids: dict[str, str]) -> HTMLResponse:
    return _page(
        request,
        "resume_help.html",
        409,
        platform="Prolific" if "PROLIFIC_PID" in ids else "MTurk",
        attempt_param="SESSION_ID" if "PROLIFIC_PID" in ids else "assignmentId",
    )


def _questions(values: dict[str, Any] | None = None) -> dict[str, Any]:
    values = values or {}
    return {
        "behavior_questions": [(k, BEHAVIOR_PROMPTS[k]) for k in BEHAVIOR_KEYS],
        "attention_questions": [(k, ATTENTION_PROMPTS[k]) for k in ATTENTION_KEYS],
        "agreement_scale": AGREEMENT_SCALE,
        "attention_scale": ATTENTION_SCALE,
        "values": {k: str(v) for k, v in values.items()},
    }


def _clip_media(clip: Clip) -> dict[str, Any]:
    return {
        "clip_id": clip.clip_id,
        "video_url": f"/media/clips/{clip.clip_id}/video.mp4",
        "poster_url": f"/media/clips/{clip.clip_id}/poster.png" if clip.poster_path else None,
        "duration_s": clip.duration_s,
    }


#: Browsers and tools ask for /favicon.ico whatever the page links; the pages link the SVG.
FAVICON = REPO_DIR / "static" / "favicon.ico"


@router.get("/favicon.ico")
def favicon() -> FileResponse:
    return FileResponse(
        FAVICON, media_type="image/x-icon", headers={"Cache-Control": "public, max-age=86400"}
    )


@router.get("/", response_class=HTMLResponse)
def landing(request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    if current_participant(request, session) is not None:
        return _redirect("/survey/next")
    return _consent_page(request, settings, {})


def _consent_page(
    request: Request, settings: Settings, ids: dict[str, str], status_code: int = 200
) -> HTMLResponse:
    try:
        consent_text = settings.consent_file.read_text(encoding="utf-8")
    except OSError as exc:
        consent_text = f"(The consent text could not be read: {exc}. Please tell the researcher.)"
    return _page(
        request,
        "consent.html",
        status_code,
        consent_html=render_plain_text(consent_text),
        ids=ids,
        preview=ids.get("assignmentId") == MTURK_PREVIEW,
        n_clips=settings.clips_per_participant,
    )


def _resume_or_refuse(
    request: Request, session: SessionDep, ids: dict[str, str]
) -> Response | None:
    """A redirect resuming the participant of this platform attempt, the resume-help page for
    a bare platform id that has started already, or None (a new participant may start)."""
    columns = _platform_ids(ids)
    try:
        found = participants.find_resumable(
            session,
            external_id=columns["external_id"],
            session_id=columns["session_id"],
            study_id=columns["study_id"],
            worker_id=columns["worker_id"],
            assignment_id=columns["assignment_id"],
        )
    except (participants.ResumeNeedsSessionError, participants.AlreadyStartedError):
        return _resume_help(request, ids)
    if found is None:
        return None
    # The holder of the platform's per-attempt id is the participant: move their session to
    # this browser (the token of the old one stops working).
    response = _redirect("/survey/next")
    _set_participant_cookie(request, response, participants.reissue_token(session, found))
    return response


@router.get("/survey/start", response_class=HTMLResponse)
def start(request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    ids = {k: v[:200] for k, v in request.query_params.items() if k in PLATFORM_PARAMS and v}
    participant = current_participant(request, session)
    if participant is not None and (
        not ids.get("PROLIFIC_PID") or ids.get("PROLIFIC_PID") == participant.external_id
    ):
        return _redirect("/survey/next")
    if ids.get("assignmentId") == MTURK_PREVIEW:
        return _consent_page(request, settings, ids)
    return _resume_or_refuse(request, session, ids) or _consent_page(request, settings, ids)


FormDep = Annotated[dict[str, str], Depends(form_data)]


@router.post("/survey/consent", response_class=HTMLResponse)
def consent(
    request: Request, session: SessionDep, settings: SettingsDep, form: FormDep
) -> Response:
    ids = {k: str(form[k])[:200] for k in PLATFORM_PARAMS if form.get(k)}
    if form.get("consent") != "yes":
        return _page(request, "declined.html")
    if ids.get("assignmentId") == MTURK_PREVIEW:
        return _consent_page(request, settings, ids, status_code=400)
    # A double click or a second tab of the same attempt resumes (one participant, not two);
    # a bare platform id that has started already gets the resume-help page.
    resumed = _resume_or_refuse(request, session, ids)
    if resumed is not None:
        return resumed
    try:
        check_creation_allowed(request)
    except HTTPException as exc:
        return _busy_page(request, (exc.headers or {}).get("Retry-After", "60"))
    try:
        token = _start(request, session, settings, ids)
    except participants.AlreadyStartedError:  # another tab of this id started a moment ago
        return _resume_help(request, ids)
    except participants.NoClipsError:
        return _page(
            request,
            "message.html",
            503,
            title="The study is not open yet",
            message="There are no clips to show yet. Please try again later.",
        )
    response = _redirect("/survey/instructions")
    _set_participant_cookie(request, response, token)
    return response


def _busy_page(request: Request, wait: str) -> Response:
    """429 for a network that has started too many participants just now (CREATE_LIMIT)."""
    busy = _page(
        request,
        "message.html",
        429,
        title="Too many people are starting from your network",
        message="Many people have just started this study from the same network. Please "
        f"try again in {wait} seconds.",
    )
    busy.headers["Retry-After"] = wait
    return busy


def _start(request: Request, session: SessionDep, settings: Settings, ids: dict[str, str]) -> str:
    """A new participant from the consent form's platform ids; their token."""
    platform = "prolific" if "PROLIFIC_PID" in ids else "mturk" if "workerId" in ids else "direct"
    columns = _platform_ids(ids)
    _, token, _ = participants.create_participant(
        session,
        settings,
        platform=platform,
        user_agent=request.headers.get("user-agent"),
        external_id=columns["external_id"],
        study_id=columns["study_id"],
        session_id=columns["session_id"],
        worker_id=columns["worker_id"],
        assignment_id=columns["assignment_id"],
        hit_id=columns["hit_id"],
    )
    return token


def _practice_clip(session: SessionDep, settings: Settings) -> Clip | None:
    if settings.practice_clip_id:
        clip = session.get(Clip, settings.practice_clip_id)
        if clip is not None:
            return clip
    return session.scalars(select(Clip).where(Clip.active).order_by(Clip.clip_id).limit(1)).first()


@router.get("/survey/instructions", response_class=HTMLResponse)
def instructions(request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    participant = current_participant(request, session)
    if participant is None:
        return _redirect("/")
    rated, total = participants.participant_progress(session, participant)
    clip = _practice_clip(session, settings)
    return _page(
        request,
        "instructions.html",
        clip=_clip_media(clip) if clip else None,
        total=total,
        started=rated > 0,
        check=None,
        **_questions(),
    )


@router.post("/survey/practice")
def practice_done(request: Request, session: SessionDep, form: FormDep) -> Response:
    # Practice answers are not stored (the practice clip only teaches the page); whether the
    # clip was watched to its end, and when the participant went on, is.
    participant = current_participant(request, session)
    if participant is None:
        return _redirect("/")
    practice.record_practice(
        session,
        participant,
        clip_id=str(form.get("clip_id") or "")[:200] or None,
        watched_s=_float_or_zero(form.get("watched_s")),
        ended=form.get("played_to_end") == "1",
    )
    return _redirect("/survey/clip")


@router.get("/survey/next")
def resume(request: Request, session: SessionDep) -> Response:
    participant = current_participant(request, session)
    if participant is None:
        return _redirect("/")
    rated, total = participants.participant_progress(session, participant)
    if rated >= total:
        return _redirect("/survey/complete")
    return _redirect("/survey/clip" if rated > 0 else "/survey/instructions")


def _clip_page(
    request: Request,
    found: participants.NextClip,
    *,
    values: dict[str, Any] | None = None,
    error: str | None = None,
    status_code: int = 200,
) -> HTMLResponse:
    check = found.assignment.check_value
    return _page(
        request,
        "clip.html",
        status_code,
        clip=_clip_media(found.clip),
        index=found.index,
        total=found.total,
        check=None if check is None else attention_check_prompt(check),
        error=error,
        **_questions(values),
    )


@router.get("/survey/clip", response_class=HTMLResponse)
def clip_page(request: Request, session: SessionDep) -> Response:
    participant = current_participant(request, session)
    if participant is None:
        return _redirect("/")
    found = participants.next_clip(session, participant)
    if found is None:
        return _redirect("/survey/complete")
    return _clip_page(request, found)


def _int_or_raw(value: Any) -> Any:
    try:
        return int(value)
    except (TypeError, ValueError):
        return value


@router.post("/survey/clip", response_class=HTMLResponse)
def submit_clip(request: Request, session: SessionDep, form: FormDep) -> Response:
    participant = current_participant(request, session)
    if participant is None:
        return _redirect("/")
    values = {k: form.get(k) for k in (*BEHAVIOR_KEYS, *ATTENTION_KEYS, "attention_check")}
    body_values = {
        "participant_id": participant.id,
        "clip_id": str(form.get("clip_id", "")),
        "behavior": {k: _int_or_raw(values[k]) for k in BEHAVIOR_KEYS},
        "attention": {k: _int_or_raw(values[k]) for k in ATTENTION_KEYS},
        "watched_s": _float_or_zero(form.get("watched_s")),
        "attention_check": _int_or_raw(values["attention_check"]),
    }
    try:
        body = ResponseIn.model_validate(body_values)
        responses.submit_response(session, body, participant_id=participant.id)
    except (ValidationError, responses.InvalidResponseError) as exc:
        found = participants.next_clip(session, participant)
        if found is None:
            return _redirect("/survey/complete")
        return _clip_page(
            request,
            found,
            values={k: v for k, v in values.items() if v is not None},
            error=_form_error(exc),
            status_code=422,
        )
    except (responses.NotAssignedError, responses.ResponseConflictError):
        # A stale tab or a double submit: the stored answer stands; carry on from the server's
        # view of where this participant is.
        pass
    return _redirect("/survey/clip")


def _float_or_zero(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return 0.0


def _form_error(exc: Exception) -> str:
    if isinstance(exc, responses.InvalidResponseError):
        if exc.field == "watched_s":
            return "Please watch the whole clip before answering."
        return "Please answer the check question."
    assert isinstance(exc, ValidationError)
    missing = []
    for error in exc.errors():
        loc = [str(p) for p in error["loc"]]
        missing.append(loc[-1] if loc else "?")
    names = ", ".join(dict.fromkeys(missing))
    return f"Please answer every question (missing or invalid: {names})."


async def _raw_body(request: Request) -> bytes:
    return await request.body()


@router.post("/survey/events", status_code=204)
def playback_event(
    request: Request, session: SessionDep, raw: Annotated[bytes, Depends(_raw_body)]
) -> Response:
    participant = current_participant(request, session)
    if participant is None:
        return Response(status_code=401)
    try:
        body = PlaybackEventIn.model_validate_json(raw)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False)
        detail = validation_detail({**e, "loc": ("body", *e["loc"])} for e in errors)
        return JSONResponse({"detail": detail}, status_code=422)
    responses.log_playback_event(
        session, participant, clip_id=body.clip_id, kind=body.kind, detail=body.detail
    )
    return Response(status_code=204)


#: Seconds the completion page waits before going back to ``TDBM_COMPLETION_URL``; the
#: participant can stop it ("Stay on this page", static/complete.js).
COMPLETION_REDIRECT_S = 10


def completion_link(url: str, code: str) -> str:
    """``url`` with the code: '{code}' replaced, else ``cc=CODE`` appended (Prolific's form)."""
    if "{code}" in url:
        return url.replace("{code}", quote(code))
    parts = urlsplit(url)
    query = f"{parts.query}&" if parts.query else ""
    return urlunsplit(parts._replace(query=query + urlencode({"cc": code})))


@router.get("/survey/complete", response_class=HTMLResponse)
def complete(request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    participant = current_participant(request, session)
    if participant is None:
        return _redirect("/")
    rated, total = participants.participant_progress(session, participant)
    if rated < total:
        return _redirect("/survey/clip")
    if participant.completed_at is None:
        begin_write(session)
        responses.mark_completed(session, participant)
        session.commit()
    code = participant.completion_code
    return _page(
        request,
        "complete.html",
        code=code,
        rated=rated,
        redirect_url=completion_link(settings.completion_url, code)
        if settings.completion_url
        else None,
        redirect_seconds=COMPLETION_REDIRECT_S,
    )
