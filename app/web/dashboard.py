"""Researcher dashboard at /dashboard: login form (sets the admin cookie) or Bearer header."""

from __future__ import annotations

import hmac

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import select

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.api.deps import ADMIN_COOKIE, SessionDep, SettingsDep, is_admin
from app.models import Fit
from app.security import admin_cookie_value
from app.services.dashboard import clip_histograms, dashboard_stats, scale_of
from app.web.render import templates

router = APIRouter(include_in_schema=False)

ADMIN_COOKIE_MAX_AGE_S = 12 * 3600


def _login_page(request: Request, status_code: int, error: str | None = None) -> HTMLResponse:
    settings = request.app.state.settings
    return templates.TemplateResponse(
        request,
        "dashboard_login.html",
        {"study_title": settings.study_title, "error": error},
        status_code=status_code,
    )


@router.get("/dashboard", response_class=HTMLResponse)
def dashboard(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    key: str = Query("aggressive"),
) -> Response:
    if not is_admin(request):
        return _login_page(request, 401)
    if key not in (*BEHAVIOR_KEYS, *ATTENTION_KEYS):
        key = "aggressive"
    latest_fit = session.scalars(select(Fit).order_by(Fit.id.desc()).limit(1)).first()
    return templates.TemplateResponse(
        request,
        "dashboard.html",
        {
            "study_title": settings.study_title,
            "stats": dashboard_stats(session),
            "key": key,
            "keys": (*BEHAVIOR_KEYS, *ATTENTION_KEYS),
            "scale": list(scale_of(key)),
            "histograms": clip_histograms(session, key),
            "latest_fit": latest_fit,
        },
    )


@router.post("/dashboard/login")
async def login(request: Request) -> Response:
    form = await request.form()
    token = str(form.get("token", ""))
    admin_token: str = request.app.state.admin_token
    if not hmac.compare_digest(token.encode(), admin_token.encode()):
        return _login_page(request, 401, error="That token is not right.")
    response = RedirectResponse("/dashboard", status_code=303)
    response.set_cookie(
        ADMIN_COOKIE,
        admin_cookie_value(admin_token),
        max_age=ADMIN_COOKIE_MAX_AGE_S,
        httponly=True,
        secure=request.app.state.settings.secure_cookies,
        samesite="strict",
        path="/",
    )
    return response


@router.post("/dashboard/logout")
def logout() -> Response:
    response = RedirectResponse("/dashboard", status_code=303)
    response.delete_cookie(ADMIN_COOKIE, path="/")
    return response
