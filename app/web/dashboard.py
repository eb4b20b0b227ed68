"""Researcher dashboard at /dashboard: a login form (a server-side session in a cookie) or the
Bearer header. Logging out revokes the session; every form carries a CSRF token
(app.security); wrong tokens count towards the client's authentication-failure limit."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import select

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.api.deps import (
    ADMIN_COOKIE,
    SessionDep,
    SettingsDep,
    admin_session,
    bearer_token,
    check_auth_allowed,
    form_data,
    is_admin_token,
    record_auth_failure,
)
from app.models import FitRow
from app.security import (
    ADMIN_SESSION_HOURS,
    check_csrf,
    end_admin_session,
    new_csrf_token,
    start_admin_session,
)
from app.services.assignment import assignment_summary
from app.services.dashboard import clip_histograms, dashboard_stats, scale_of
from app.web.render import templates

router = APIRouter(include_in_schema=False)

#: Double-submit cookie of the login form (no session exists yet to hold its CSRF token).
LOGIN_CSRF_COOKIE = "tdbm_login_csrf"
LOGIN_CSRF_MAX_AGE_S = 3600

FormDep = Annotated[dict[str, str], Depends(form_data)]


def _login_page(request: Request, status_code: int, error: str | None = None) -> HTMLResponse:
    settings = request.app.state.settings
    token = new_csrf_token()
    response = templates.TemplateResponse(
        request,
        "dashboard_login.html",
        {"study_title": settings.study_title, "error": error, "csrf_token": token},
        status_code=status_code,
    )
    response.set_cookie(
        LOGIN_CSRF_COOKIE,
        token,
        max_age=LOGIN_CSRF_MAX_AGE_S,
        httponly=True,
        secure=settings.secure_cookies,
        samesite="strict",
        path="/dashboard",
    )
    return response


@router.get("/dashboard", response_class=HTMLResponse)
def dashboard(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    key: str = Query("aggressive"),
) -> Response:
    presented = bearer_token(request)
    login = None if presented is not None else admin_session(request, session)
    if presented is not None:
        # A token in the header is guarded as on the researcher API: a client over its failure
        # limit gets 429 and a wrong token counts (the login page itself stays reachable; its
        # form is guarded on submission).
        check_auth_allowed(request)
        if not is_admin_token(request, presented):
            record_auth_failure(request)
            return _login_page(request, 401)
    if presented is None and login is None:
        return _login_page(request, 401)
    if key not in (*BEHAVIOR_KEYS, *ATTENTION_KEYS):
        key = "aggressive"
    latest_fit = session.scalars(select(FitRow).order_by(FitRow.id.desc()).limit(1)).first()
    return templates.TemplateResponse(
        request,
        "dashboard.html",
        {
            "study_title": settings.study_title,
            "stats": dashboard_stats(session),
            "assignment": assignment_summary(session, settings),
            "key": key,
            "keys": (*BEHAVIOR_KEYS, *ATTENTION_KEYS),
            "scale": list(scale_of(key)),
            "histograms": clip_histograms(session, key),
            "latest_fit": latest_fit,
            # Scripts with the Bearer header need no CSRF token; the cookie session has one.
            "csrf_token": login.csrf_token if login is not None else "",
        },
    )


@router.post("/dashboard/login")
def login(request: Request, session: SessionDep, form: FormDep) -> Response:
    check_auth_allowed(request)
    if not check_csrf(request.cookies.get(LOGIN_CSRF_COOKIE), form.get("csrf_token")):
        return _login_page(request, 403, error="The form had expired; please log in again.")
    if not is_admin_token(request, form.get("token", "")):
        record_auth_failure(request)
        return _login_page(request, 401, error="That token is not right.")
    cookie, _ = start_admin_session(session)
    response = RedirectResponse("/dashboard", status_code=303)
    response.set_cookie(
        ADMIN_COOKIE,
        cookie,
        max_age=ADMIN_SESSION_HOURS * 3600,
        httponly=True,
        secure=request.app.state.settings.secure_cookies,
        samesite="strict",
        path="/",
    )
    response.delete_cookie(LOGIN_CSRF_COOKIE, path="/dashboard")
    return response


@router.post("/dashboard/logout")
def logout(request: Request, session: SessionDep, form: FormDep) -> Response:
    login = admin_session(request, session)
    if login is not None:
        if not check_csrf(login.csrf_token, form.get("csrf_token")):
            return HTMLResponse("Missing or wrong CSRF token: reload the dashboard.", 403)
        end_admin_session(session, request.cookies.get(ADMIN_COOKIE))
    response = RedirectResponse("/dashboard", status_code=303)
    response.delete_cookie(ADMIN_COOKIE, path="/")
    return response
