"""Hardening of the web app: security headers and a strict CSP on every page type,
no inline script or style anywhere, cross-site POSTs and CSRF refused, logout revoking the
session, the per-client limit on failed authentications, body caps named in 413s, JSON too
deep for the parser, and a lost database answered 503 + Retry-After instead of 500."""

from __future__ import annotations

from typing import Any

import pytest
from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from app.main import create_app
from app.models import AdminSession, Participant
from tests.app.test_pages import PROLIFIC, consent, dashboard_login, form_answers, hidden_fields
from tests.app.test_survey_api import answer, start

SITE = "https://testserver"
EVIL = "https://evil.example"


def _directives(policy: str) -> dict[str, set[str]]:
    out = {}
    for part in policy.split(";"):
        name, *values = part.split()
        out[name] = set(values)
    return out


def assert_security_headers(r: Any, *, https: bool = True) -> None:
    h = r.headers
    csp = _directives(h["content-security-policy"])
    for directive in ("script-src", "style-src"):
        assert csp[directive] == {"'self'"}, (r.url, csp)  # no 'unsafe-inline', no nonce
    assert csp["default-src"] == {"'self'"} and csp["object-src"] == {"'none'"}
    assert csp["frame-ancestors"] == {"'none'"} and csp["base-uri"] == {"'none'"}
    assert csp["form-action"] == {"'self'"}
    assert h["x-content-type-options"] == "nosniff"
    assert h["x-frame-options"] == "DENY"
    assert h["referrer-policy"] == "same-origin"
    assert ("strict-transport-security" in h) is https
    if https:
        assert h["strict-transport-security"].startswith("max-age=31536000")


def assert_no_inline_code(r: Any) -> None:
    """What a strict CSP would block: inline <script>/<style>, style= and on…= attributes."""
    page = BeautifulSoup(r.text, "html.parser")
    assert page.find("html") is not None, r.url
    for script in page.find_all("script"):
        assert script.get("src") and not script.get_text(strip=True), (r.url, script)
    assert page.find_all("style") == [], r.url
    for element in page.find_all(True):
        for attribute in element.attrs:
            assert attribute != "style" and not attribute.startswith("on"), (r.url, element)


def _admin_client(app: Any, token: str) -> TestClient:
    c = TestClient(app, base_url=SITE)
    c.__enter__()
    assert dashboard_login(c, token).status_code == 303
    return c


def test_every_page_type_has_the_headers_and_no_inline_code(
    make_settings: Any, imported_clips: list[str], admin_headers: dict[str, str], monkeypatch: Any
) -> None:
    app = create_app(make_settings(completion_url="https://app.prolific.com/submissions/complete"))
    pages, other = [], []
    with TestClient(app, base_url=SITE) as c:
        pages += [c.get("/"), c.get(PROLIFIC), c.get("/dashboard")]  # consent, start, login
        consent(c)
        pages += [c.get("/survey/instructions"), c.get("/survey/clip")]
        for _ in range(3):
            c.post("/survey/clip", data=form_answers(c.get("/survey/clip").text))
        pages.append(c.get("/survey/complete"))
        with TestClient(app, base_url=SITE) as stranger:  # resume help, declined
            pages.append(stranger.get("/survey/start?PROLIFIC_PID=pid-42"))
            pages.append(stranger.post("/survey/consent", data={"consent": "no"}))
        pages.append(c.get("/dashboard", headers=admin_headers))
        other += [
            c.get("/api/v1/clips", headers=admin_headers),
            c.get("/api/v1/responses?format=csv", headers=admin_headers),
            c.get("/api/v1/clips"),  # 401
            c.get("/no/such/page"),  # 404
            c.get("/openapi.json"),
            c.get("/healthz"),
            c.get("/static/survey.css"),
            c.get(f"/media/clips/{imported_clips[0]}/video.mp4"),
            c.post("/api/v1/responses", content=b"x" * 70_000),  # 413 from the middleware
        ]
        # The busy page (a database that went away) is a page too.
        from app.services import participants as survey

        def lost(*args: Any) -> Any:
            raise OperationalError("SELECT 1", {}, Exception("server closed the connection"))

        monkeypatch.setattr(survey, "next_clip", lost)
        with TestClient(app, base_url=SITE) as again:
            consent(again, "/survey/start?workerId=W2&assignmentId=A2")
            pages.append(again.get("/survey/clip"))
    statuses = [r.status_code for r in pages]
    assert statuses == [200, 200, 401, 200, 200, 200, 409, 200, 200, 503], statuses
    for r in pages:
        assert_security_headers(r)
        assert_no_inline_code(r)
    assert [r.status_code for r in other] == [200, 200, 401, 404, 200, 200, 200, 200, 413]
    for r in other:
        assert_security_headers(r)
    # Personal data is not cached by shared caches; videos keep their public caching.
    assert other[1].headers["cache-control"] == "no-store"
    assert other[7].headers["cache-control"].startswith("public")


def test_plain_http_gets_no_hsts(client: TestClient, settings: Any) -> None:
    with TestClient(create_app(settings), base_url="http://testserver") as c:
        assert_security_headers(c.get("/"), https=False)


def test_docs_page_allows_only_its_cdn_and_its_own_nonce(client: TestClient) -> None:
    r = client.get("/docs")
    csp = _directives(r.headers["content-security-policy"])
    (nonce,) = [v for v in csp["script-src"] if v.startswith("'nonce-")]
    page = BeautifulSoup(r.text, "html.parser")
    inline = [s for s in page.find_all("script") if not s.get("src")]
    assert inline and all(f"'nonce-{s['nonce']}'" == nonce for s in inline)
    assert csp["script-src"] == {"https://cdn.jsdelivr.net", nonce}
    assert csp["frame-ancestors"] == {"'none'"}
    assert (
        client.get("/docs").headers["content-security-policy"]
        != r.headers["content-security-policy"]
    )  # a new nonce per page


def test_cross_site_posts_are_refused(
    client: TestClient, imported_clips: list[str], db_session: Session, admin_headers: Any
) -> None:
    form = {"consent": "yes", "PROLIFIC_PID": "pid-1", "SESSION_ID": "s1"}
    r = client.post("/survey/consent", data=form, headers={"Origin": EVIL})
    assert r.status_code == 403 and "cross-site" in r.json()["detail"]
    r = client.post("/survey/consent", data=form, headers={"Referer": f"{EVIL}/page"})
    assert r.status_code == 403
    assert db_session.scalars(select(Participant)).all() == []
    # The same form from the study's own pages (or from a program, with neither header) works.
    ok = client.post("/survey/consent", data=form, headers={"Origin": SITE}, follow_redirects=False)
    assert ok.status_code == 303
    token = admin_headers["Authorization"][7:]
    assert dashboard_login(client, token).status_code == 303
    assert client.post("/dashboard/logout", headers={"Origin": EVIL}).status_code == 403
    refit = client.post("/api/v1/fits", json={}, headers={"Origin": "null"})
    assert refit.status_code == 403


def test_cookie_state_changes_need_the_csrf_token(
    app: Any, imported_clips: list[str], admin_headers: dict[str, str], db_session: Session
) -> None:
    token = admin_headers["Authorization"][7:]
    with TestClient(app, base_url=SITE) as c:
        # Login form: the token in the form must match the login page's cookie.
        c.get("/dashboard")
        forged = c.post("/dashboard/login", data={"token": token, "csrf_token": "guess"})
        assert forged.status_code == 403
        page = BeautifulSoup(forged.text, "html.parser")  # a fresh form and cookie
        fields = hidden_fields(page.select_one("form[action='/dashboard/login']"))
        assert c.post("/dashboard/login", data=fields | {"token": token}).status_code == 200
        csrf = BeautifulSoup(c.get("/dashboard").text, "html.parser").select_one(
            "meta[name=csrf-token]"
        )["content"]
        assert csrf
        # Refit with the cookie: refused without the page's token, accepted with it (a 422
        # here only because no responses exist yet: the request got past the CSRF check).
        assert c.post("/api/v1/fits", json={}).status_code == 403
        wrong = c.post("/api/v1/fits", json={}, headers={"X-CSRF-Token": "x" * 43})
        assert wrong.status_code == 403
        assert c.post("/api/v1/fits", json={}, headers={"X-CSRF-Token": csrf}).status_code == 422
        # Scripts with the Bearer header need no CSRF token.
        bearer = c.post("/api/v1/fits", json={}, headers=admin_headers)
        assert bearer.status_code == 422
        # Logout without the token does nothing.
        assert c.post("/dashboard/logout", data={}).status_code == 403
        assert c.get("/dashboard").status_code == 200
    assert len(db_session.scalars(select(AdminSession)).all()) == 1


def test_logout_revokes_the_session_cookie(
    app: Any, imported_clips: list[str], admin_headers: dict[str, str], db_session: Session
) -> None:
    token = admin_headers["Authorization"][7:]
    with TestClient(app, base_url=SITE) as c:
        assert dashboard_login(c, token).status_code == 303
        old = c.cookies.get("tdbm_admin")
        assert c.get("/api/v1/clips").status_code == 200
        page = BeautifulSoup(c.get("/dashboard").text, "html.parser")
        fields = hidden_fields(page.select_one("form[action='/dashboard/logout']"))
        r = c.post("/dashboard/logout", data=fields, follow_redirects=False)
        assert r.status_code == 303
    assert db_session.scalars(select(AdminSession)).one().revoked_at is not None
    with TestClient(app, base_url=SITE, cookies={"tdbm_admin": old}) as replay:
        assert replay.get("/api/v1/clips").status_code == 401
        assert replay.get("/dashboard").status_code == 401  # the login form again
        assert replay.post("/api/v1/fits", json={}).status_code in (401, 403)


def test_failed_admin_authentications_are_limited_per_client(
    make_settings: Any, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    app = create_app(make_settings(auth_failures_limit="3/minute"))
    wrong = {"Authorization": "Bearer " + "w" * 40}
    with TestClient(app, base_url=SITE, client=("203.0.113.5", 4000)) as attacker:
        assert [attacker.get("/api/v1/clips", headers=wrong).status_code for _ in range(3)] == [
            401
        ] * 3
        blocked = attacker.get("/api/v1/clips", headers=admin_headers)  # even the right token
        assert blocked.status_code == 429 and 1 <= int(blocked.headers["retry-after"]) <= 60
        assert dashboard_login(attacker, admin_headers["Authorization"][7:]).status_code == 429
        # Participant routes keep their own counter: a participant behind this address goes on.
        started = attacker.post("/api/v1/participants", json={})
        assert started.status_code == 201
        pid, token = started.json()["participant_id"], started.json()["token"]
        own = {"Authorization": f"Bearer {token}"}
        assert attacker.get(f"/api/v1/participants/{pid}/next", headers=own).status_code == 200
    with TestClient(app, base_url=SITE, client=("198.51.100.7", 4000)) as researcher:
        assert researcher.get("/api/v1/clips", headers=admin_headers).status_code == 200
        # Wrong logins count too; unknown participant tokens do not count here.
        assert dashboard_login(researcher, "nope").status_code == 401
        assert dashboard_login(researcher, "nope").status_code == 401
        bad = {"Authorization": "Bearer 0123.456"}
        for _ in range(5):
            assert researcher.get("/api/v1/participants/0123/next", headers=bad).status_code == 401
        assert researcher.get("/api/v1/clips", headers=admin_headers).status_code == 200
        assert dashboard_login(researcher, "nope").status_code == 401
        assert researcher.get("/api/v1/clips", headers=admin_headers).status_code == 429


def test_wrong_bearer_tokens_on_the_dashboard_count_as_failures(
    make_settings: Any, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    app = create_app(make_settings(auth_failures_limit="3/minute"))
    wrong = {"Authorization": "Bearer " + "w" * 40}
    with TestClient(app, base_url=SITE, client=("203.0.113.9", 4000)) as attacker:
        assert [attacker.get("/dashboard", headers=wrong).status_code for _ in range(3)] == [
            401
        ] * 3
        assert attacker.get("/dashboard", headers=admin_headers).status_code == 429
        assert attacker.get("/api/v1/clips", headers=admin_headers).status_code == 429
    with TestClient(app, base_url=SITE, client=("198.51.100.9", 4000)) as researcher:
        assert researcher.get("/dashboard", headers=admin_headers).status_code == 200


@pytest.mark.parametrize(
    ("path", "limit"),
    [
        ("/api/v1/responses", "64,000"),
        ("/api/v1/participants", "64,000"),
        ("/survey/consent", "64,000"),
        ("/dashboard/login", "64,000"),
        ("/api/v1/fits", "64,000"),
        ("/api/v1/planner/evaluate", "16,000,000"),
    ],
)
def test_bodies_over_the_limit_are_413_naming_it(client: TestClient, path: str, limit: str) -> None:
    size = 16_000_001 if "planner" in path else 64_001
    r = client.post(path, content=b"{" * size, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and f"the limit is {limit} bytes" in r.json()["detail"]
    assert r.headers["connection"] == "close"

    def chunks() -> Any:  # no Content-Length: counted as it arrives
        for _ in range(size // 1000 + 1):
            yield b" " * 1000

    r = client.post(path, content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and f"the limit of {limit} bytes" in r.json()["detail"]


def test_json_nested_too_deeply_is_422_not_400_or_500(
    client: TestClient, imported_clips: list[str]
) -> None:
    pid, auth, _ = start(client)
    deep = b"[" * 5000 + b"]" * 5000
    headers = auth | {"Content-Type": "application/json"}
    for path in ("/api/v1/responses", "/api/v1/participants", "/api/v1/planner/evaluate"):
        r = client.post(path, content=deep, headers=headers)
        assert r.status_code == 422, (path, r.text)
        assert r.json()["detail"][0]["type"] == "json_invalid"


def test_a_lost_database_is_503_with_retry_after_for_programs(
    client: TestClient, imported_clips: list[str], monkeypatch: Any
) -> None:
    from app.services import responses as survey

    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]

    def lost(*args: Any, **kwargs: Any) -> Any:
        raise OperationalError("INSERT", {}, Exception("terminating connection"))

    monkeypatch.setattr(survey, "submit_response", lost)
    r = client.post("/api/v1/responses", json=answer(pid, clip), headers=auth)
    assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1
    assert "retry" in r.json()["detail"]
