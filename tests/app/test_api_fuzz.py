"""API fuzzing with Schemathesis against the app's own OpenAPI schema.

Every operation gets up to :data:`MAX_EXAMPLES` generated requests (valid and invalid bodies,
odd path and query values), authenticated as the API expects: researcher routes with the admin
token, participant routes with a real participant's token, and that participant's id in the
path for most examples (a random id otherwise, which must be a documented 403). Schemathesis's
checks then require: no 5xx, only documented status codes, content types and headers as
documented, and every response body valid against its schema.
"""

from __future__ import annotations

import re
import zlib
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis.checks import positive_data_acceptance

from app.main import create_app
from tests.app.test_pages import dashboard_login
from tests.app.test_survey_api import answer, start

#: Examples per operation: enough to find the classic mistakes, few enough for CI (~1 min).
MAX_EXAMPLES = 40

pytestmark = [pytest.mark.slow, pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)]


@pytest.fixture
def participant(client: Any, imported_clips: list[str]) -> dict[str, Any]:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    assert client.post("/api/v1/responses", json=answer(pid, clip), headers=auth).status_code == 201
    return {"id": pid, "auth": auth}


def _operations(app: Any) -> list[Any]:
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    return [result.ok() for result in schema.get_all_operations()]


def _fuzz(operation: Any, headers: dict[str, str], participant_id: str) -> None:
    @given(case=operation.as_strategy())
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
        derandomize=True,  # the same examples on every run: a failure is reproducible
        database=None,
    )
    def check(case: Any) -> None:
        if "{participant_id}" in case.operation.path:
            generated = str(case.path_parameters.get("participant_id", ""))
            if zlib.crc32(generated.encode()) % 4:  # mostly the real one, sometimes not
                case.path_parameters["participant_id"] = participant_id
        # Not checked: positive_data_acceptance demands a 2xx for every schema-valid body, but
        # a valid body can still name a clip this participant was not assigned (a documented
        # 403) or ask a refit of data that cannot give one (a documented 422).
        case.call_and_validate(headers=headers, excluded_checks=[positive_data_acceptance])

    check()


def test_api_conforms_to_its_schema(
    app: Any, participant: dict[str, Any], admin_headers: dict[str, str]
) -> None:
    # Operations are walked here rather than through Schemathesis's pytest integration
    # (``from_fixture``), which does not run under pytest 9.
    operations = _operations(app)
    assert len(operations) >= 15, [op.label for op in operations]
    failures = []
    for operation in operations:
        tags = operation.definition.raw.get("tags", [])
        headers = participant["auth"] if "survey" in tags else admin_headers
        try:
            _fuzz(operation, headers, participant["id"])
        except (Exception, BaseExceptionGroup) as exc:  # fuzz all; report every failure
            failures.append(f"{operation.label}: {exc}")
    assert not failures, "\n\n".join(failures)


#: Statuses the middleware may give any operation (cross-site refusal, body deadline and cap,
#: busy): documented on every operation, each tested once in test_security.py and
#: test_server_limits.py rather than once per operation here.
MIDDLEWARE_STATUSES = {"408", "413", "503"}


class Observed:
    """(METHOD, path template, status) of every response a client saw."""

    def __init__(self, templates: list[tuple[str, str]]) -> None:
        self.seen: set[tuple[str, str, str]] = set()
        self._patterns = [
            (method, template, re.compile("^" + re.sub(r"\{[^}]+\}", "[^/]+", template) + "$"))
            for method, template in templates
        ]

    def __call__(self, response: Any) -> None:
        request = response.request
        for method, template, pattern in self._patterns:
            if method == request.method and pattern.match(request.url.path):
                self.seen.add((method, template, str(response.status_code)))


def test_every_documented_status_is_really_returned(
    make_settings: Any,
    tmp_path: Any,
    import_clips: Any,
    write_manifest: Any,
    admin_headers: dict[str, str],
    h264_mp4: Any,
) -> None:
    from tests.app.test_fits_api import N_CLIPS, _clip_features, _run_survey

    import_clips(
        write_manifest(tmp_path / "c", N_CLIPS, features=_clip_features(N_CLIPS), video=h264_mp4)
    )
    app = create_app(make_settings(clips_per_participant=6, auth_failures_limit="40/minute"))
    documented = {
        (method.upper(), path, code)
        for path, operations in app.openapi()["paths"].items()
        for method, operation in operations.items()
        for code, response in operation["responses"].items()
        if code not in MIDDLEWARE_STATUSES
        and not (code == "403" and response["description"].startswith("refused: a cross-site"))
    }
    observed = Observed(sorted({(m, p) for m, p, _ in documented}))
    hooks = {"response": [observed]}
    with TestClient(app, base_url="https://testserver") as c:
        c.event_hooks = hooks
        admin = admin_headers
        # --- participants and responses
        pid, auth, _ = start(c)
        other, other_auth, _ = start(c)
        c.post("/api/v1/participants", json={"external_id": 5})  # 422
        c.post("/api/v1/participants", json={"external_id": "p-1", "session_id": "s-1"})  # 201
        c.post("/api/v1/participants", json={"external_id": "p-1", "session_id": "s-1"})  # 200
        c.post("/api/v1/participants", json={"external_id": "p-1"})  # 409
        for path in (f"/api/v1/participants/{pid}", f"/api/v1/participants/{pid}/next"):
            c.get(path, headers=auth)  # 200
            c.get(path)  # 401
            c.get(path.replace(pid, other), headers=auth)  # 403
        clip = c.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
        c.post("/api/v1/responses", json=answer(pid, clip), headers=auth)  # 201
        c.post("/api/v1/responses", json=answer(pid, clip), headers=auth)  # 200
        c.post("/api/v1/responses", json=answer(pid, clip, watched_s=99.0), headers=auth)  # 409
        c.post("/api/v1/responses", json=answer(pid, "clip-011x"), headers=auth)  # 403
        c.post("/api/v1/responses", json=answer(pid, clip, watched_s=-1), headers=auth)  # 422
        c.post("/api/v1/responses", json=answer(pid, clip))  # 401
        events = f"/api/v1/participants/{pid}/events"
        c.post(events, json={"kind": "stalled"}, headers=auth)  # 201
        c.post(events, json={"kind": "Not A Kind"}, headers=auth)  # 422
        c.post(events, json={"kind": "stalled"})  # 401
        c.post(events.replace(pid, other), json={"kind": "stalled"}, headers=auth)  # 403
        while (r := c.get(f"/api/v1/participants/{pid}/next", headers=auth)).status_code == 200:
            c.post("/api/v1/responses", json=answer(pid, r.json()["clip_id"]), headers=auth)
        # (the loop ended on the 204)
        # --- researcher exports, fits, model
        for path in ("/api/v1/responses", "/api/v1/clips", "/api/v1/fits", "/api/v1/fits/latest"):
            c.get(path, headers=admin)
            c.get(path)  # 401
        c.get("/api/v1/responses?format=xml", headers=admin)  # 422
        c.get("/api/v1/clips?feature_set=nope", headers=admin)  # 422
        c.post("/api/v1/fits", json={}, headers=admin)  # 422: too few responses
        c.post("/api/v1/fits", json={})  # 401
        assert dashboard_login(c, admin["Authorization"][7:]).status_code == 303
        c.post("/api/v1/fits", json={})  # 403: the cookie without the CSRF token
        c.cookies.clear()
        _run_survey(c, 12)
        fit = c.post("/api/v1/fits", json={"n_boot": 0}, headers=admin).json()  # 201
        for path in (f"/api/v1/fits/{fit['id']}", f"/api/v1/fits/{fit['id']}/figures/lasso.png"):
            c.get(path, headers=admin)  # 200
            c.get(path)  # 401
            c.get(path.replace(f"/{fit['id']}", "/999"), headers=admin)  # 404
            c.get(path.replace(f"/{fit['id']}", "/x"), headers=admin)  # 422
        c.get("/api/v1/fits/latest", headers=admin)
        c.get("/api/v1/models/paper-2018", headers=admin)  # 200
        c.get("/api/v1/models/paper-2018?scaling=median", headers=admin)  # 422
        c.get("/api/v1/models/paper-2018")  # 401
        # --- planner
        from tests.app.test_planner import scene

        c.post("/api/v1/planner/evaluate", json=scene())  # 200
        feats = {"s_center": 1.0, "v_nei": 10.0, "s_front": 20.0, "v_avg": 25.0, "j_l": 0.3}
        by_features = [{"id": "f", "x": 40, "y": 9.25, "speed": 28, "features": feats}]
        c.post("/api/v1/planner/evaluate", json=scene(neighbors=by_features, model=999))  # 404
        c.post("/api/v1/planner/evaluate", json=scene(horizon_s=-1))  # 422
        many = [{"id": str(i), "x": 10.0 * i, "y": 1.85, "speed": 20} for i in range(200)]
        work = scene(neighbors=many, horizon_s=10.0, dt=0.02, cost="autonovi")
        c.post("/api/v1/planner/evaluate", json={"scenes": [work] * 20})  # 413: too much work
        # --- media
        video = f"/media/clips/{clip}/video.mp4"
        whole = c.get(video)  # 200
        c.get(video, headers={"Range": "bytes=0-99"})  # 206
        c.get(video, headers={"If-None-Match": whole.headers["etag"]})  # 304
        c.get(video, headers={"Range": "bytes=999999999-"})  # 416
        c.get("/media/clips/no-such-clip/video.mp4")  # 404
        poster = f"/media/clips/{clip}/poster.png"
        for headers in ({}, {"Range": "bytes=0-3"}, {"Range": "bytes=99999-"}):
            c.get(poster, headers=headers)
        c.get(poster, headers={"If-None-Match": c.get(poster).headers["etag"]})
        c.get("/media/clips/no-such-clip/poster.png")
    # --- 429: a client over each limit (admin failures, the participant's failures, creations)
    limited = create_app(
        make_settings(
            auth_failures_limit="1/minute",
            participant_failures_limit="1/minute",
            create_limit="1/minute",
        )
    )
    with TestClient(limited, base_url="https://testserver", client=("192.0.2.9", 1)) as c:
        c.event_hooks = hooks
        c.get("/api/v1/clips", headers={"Authorization": "Bearer " + "z" * 40})
        c.get(f"/api/v1/participants/{pid}", headers={"Authorization": f"Bearer {pid}.wrong"})
        c.post("/api/v1/participants", json={})  # 201: the one creation allowed
        bodies = {
            "/api/v1/responses": answer(pid, clip),
            "/api/v1/participants/{participant_id}/events": {"kind": "stalled"},
        }
        participant_paths = {"/api/v1/responses", *(p for p in bodies if "{participant_id}" in p)}
        for method, path, code in sorted(documented):
            if code == "429":
                url = path.replace("{participant_id}", pid).replace("{fit_id}", "1")
                body = bodies.get(path, {}) if method == "POST" else None
                mine = path.startswith("/api/v1/participants/") or path in participant_paths
                headers = (
                    auth
                    if mine and not (method == "GET" and path == "/api/v1/responses")
                    else admin
                )
                c.request(method, url.replace("{name}", "lasso"), headers=headers, json=body)
        # 422: a control character in the query string, on every operation (app.web.limits).
        for method, path, _ in sorted(documented):
            url = path.replace("{participant_id}", pid).replace("{fit_id}", "1")
            c.request(method, url.replace("{name}", "lasso") + "?q=%00", headers=admin)
    missing = sorted(documented - observed.seen)
    assert missing == [], missing
    # And nothing undocumented was seen along the way.
    undocumented = {(m, p, s) for m, p, s in observed.seen if s not in MIDDLEWARE_STATUSES}
    assert sorted(undocumented - documented) == []
