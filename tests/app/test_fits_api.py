"""REST round trip of the mapping service on SQLite and PostgreSQL (tests/app/conftest.py)."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

import analysis.mapping as mapping
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS
from analysis.mapping import FitParams
from app.main import create_app
from app.models import Clip, FitFigure, FitRow, Participant
from app.models import ResponseRow as Response
from app.services import fits as service

SCHEMA = json.loads((Path(mapping.__file__).with_name("fit.schema.json")).read_text())
N_CLIPS = 12


def mapping_error(r: Any) -> str:
    """The reason of a 422 from the mapping routes: one entry, the schema's list shape."""
    (entry,) = r.json()["detail"]
    assert set(entry) == {"field", "loc", "msg", "type"} and entry["type"] == "mapping_error"
    return entry["msg"]


def _clip_features(n: int, seed: int = 0) -> list[dict[str, float | None]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        feats = {k: float(v) for k, v in zip(FEATURE_KEYS, rng.random(10) * 10, strict=True)}
        if i % 4 == 0:
            feats["s_front"] = None  # no leader in this clip
        out.append(feats)
    return out


def _ratings(features: dict[str, float | None], rng: np.random.Generator) -> dict[str, Any]:
    """A rater who finds fast, weaving drivers aggressive (plus seeded noise)."""
    risk = 0.3 * (features["v_nei"] - 5) + 0.2 * (features["s_center"] - 5)
    noise_b, noise_a = rng.normal(0, 0.8, 6), rng.normal(0, 0.6, 4)
    signs = np.array([1, 1, 1, -1, -1, -1])
    behavior = np.clip(np.round(signs * risk + noise_b), -3, 3).astype(int)
    attention = np.clip(np.round(0.5 * risk + noise_a), -2, 2).astype(int)
    return {
        "behavior": dict(zip(BEHAVIOR_KEYS, behavior.tolist(), strict=True)),
        "attention": dict(zip(ATTENTION_KEYS, attention.tolist(), strict=True)),
    }


@pytest.fixture
def survey_client(
    make_settings: Callable[..., Any],
    tmp_path: Path,
    import_clips: Callable[[Path], Any],
    write_manifest: Callable[..., Path],
):
    import_clips(write_manifest(tmp_path / "clips", N_CLIPS, features=_clip_features(N_CLIPS)))
    with TestClient(
        create_app(make_settings(clips_per_participant=6)), base_url="https://testserver"
    ) as client:
        yield client


def _run_survey(client: TestClient, n_participants: int, seed: int = 0) -> list[int]:
    """Participants rate their assigned clips through the survey API; returns response ids."""
    rng = np.random.default_rng(seed)
    features = {f"clip-{i:03d}": f for i, f in enumerate(_clip_features(N_CLIPS))}
    ids = []
    for _ in range(n_participants):
        created = client.post("/api/v1/participants", json={}).json()
        auth = {"Authorization": f"Bearer {created['token']}"}
        while (
            nxt := client.get(
                f"/api/v1/participants/{created['participant_id']}/next", headers=auth
            )
        ).status_code == 200:
            clip_id = nxt.json()["clip_id"]
            body = {
                "participant_id": created["participant_id"],
                "clip_id": clip_id,
                "watched_s": 15.0,
                **_ratings(features[clip_id], rng),
            }
            r = client.post("/api/v1/responses", json=body, headers=auth)
            assert r.status_code == 201, r.text
            ids.append(r.json()["response_id"])
    return ids


def test_refit_round_trip_through_the_rest_api(survey_client, admin_headers):
    ids = _run_survey(survey_client, 24)
    r = survey_client.post("/api/v1/fits", headers=admin_headers)
    assert r.status_code == 201, r.text
    fit = r.json()
    jsonschema.validate(fit, SCHEMA)
    assert fit["n_responses"] == len(ids) == 24 * 6
    assert fit["n_participants"] == 24 and fit["n_clips"] == N_CLIPS
    assert (fit["response_id_min"], fit["response_id_max"]) == (min(ids), max(ids))
    assert fit["behavior"]["features"] == ["s_center", "v_nei", "s_front", "v_avg", "j_l"]
    assert set(fit["figures"]) == {"lasso", "pca_labels", "pca_attention"}
    # The raters' rule: v_nei raises aggressiveness and lowers carefulness.
    v_nei = fit["behavior"]["features"].index("v_nei")
    assert fit["behavior"]["coefficients"]["aggressive"][v_nei] > 0
    assert fit["behavior"]["coefficients"]["careful"][v_nei] < 0
    assert fit["pca"]["pc1_loadings"]["careful"] > 0

    assert survey_client.get(f"/api/v1/fits/{fit['id']}", headers=admin_headers).json() == fit
    assert survey_client.get("/api/v1/fits/latest", headers=admin_headers).json() == fit
    listed = survey_client.get("/api/v1/fits", headers=admin_headers).json()
    assert [f["id"] for f in listed] == [fit["id"]]
    for name in fit["figures"]:
        png = survey_client.get(
            f"/api/v1/fits/{fit['id']}/figures/{name}.png", headers=admin_headers
        )
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        assert png.content.startswith(b"\x89PNG\r\n\x1a\n")
    # The stored payload reads back into the record the planner uses.
    assert mapping.Fit.from_dict(fit).to_dict() == fit


def test_refit_with_given_feature_lists(survey_client, admin_headers):
    _run_survey(survey_client, 12, seed=1)
    body = {
        "behavior_features": ["v_nei", "s_center"],
        "attention_features": ["v_nei"],
        "n_boot": 50,
    }
    fit = survey_client.post("/api/v1/fits", json=body, headers=admin_headers).json()
    jsonschema.validate(fit, SCHEMA)
    assert fit["behavior"]["features"] == ["v_nei", "s_center"]
    assert fit["s_tdbm"]["features"] == ["v_nei", "s_center"]
    assert len(fit["attention"]["coefficients"]["far"]) == 2
    assert fit["bootstrap"]["n_boot"] == 50


def test_refit_with_a_penalised_method(survey_client, admin_headers):
    _run_survey(survey_client, 12, seed=1)
    body = {
        "behavior_features": ["v_nei", "s_center"],
        "attention_features": ["v_nei"],
        "method": "elastic_net",
    }
    fit = survey_client.post("/api/v1/fits", json=body, headers=admin_headers).json()
    jsonschema.validate(fit, SCHEMA)
    assert fit["params"]["method"] == "elastic_net" and fit["params"]["transforms"] == "declared"
    assert fit["bootstrap"] is None and len(fit["notes"]["penalty"]["behavior"]["alpha"]) == 6
    assert mapping.Fit.from_dict(fit).params.method == "elastic_net"
    r = survey_client.post("/api/v1/fits", json={"method": "lasso"}, headers=admin_headers)
    assert r.status_code == 422


def test_paper_model_endpoint(client, admin_headers):
    r = client.get("/api/v1/models/paper-2018", headers=admin_headers)
    assert r.status_code == 200
    jsonschema.validate(r.json(), SCHEMA)
    assert r.json()["s_tdbm"]["coefficients"] == [-4.78, -7.89, 2.24, 1.69, -0.83, 4.69]


def test_fit_routes_need_the_admin_token(client):
    for path in ("/api/v1/fits", "/api/v1/fits/latest", "/api/v1/models/paper-2018"):
        assert client.get(path).status_code == 401
    assert client.post("/api/v1/fits").status_code == 401


def test_missing_fits_are_404_with_the_reason(client, admin_headers):
    r = client.get("/api/v1/fits/latest", headers=admin_headers)
    assert r.status_code == 404 and "no fit is stored yet" in r.json()["detail"]
    assert client.get("/api/v1/fits/99", headers=admin_headers).status_code == 404
    assert client.get("/api/v1/fits/99/figures/lasso.png", headers=admin_headers).status_code == 404


# --- 422: the stored survey cannot give a fit ---------------------------------------------


def _insert(engine: Engine, rows: list[dict[str, Any]]) -> None:
    """Responses straight into the database (participants created as needed)."""
    with Session(engine) as session, session.begin():
        for pid in sorted({r["participant_id"] for r in rows}):
            session.add(
                Participant(
                    id=pid, token_hash="0" * 64, completion_code="C", platform="api", seed=0
                )
            )
        session.flush()
        session.add_all(Response(watched_s=15.0, **r) for r in rows)


def _rows(
    clip_ids: list[str], n_participants: int, *, seed: int = 0, constant: str | None = None
) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n_participants):
        for clip_id in clip_ids:
            values = {k: int(rng.integers(-3, 4)) for k in BEHAVIOR_KEYS}
            values |= {k: int(rng.integers(-2, 3)) for k in ATTENTION_KEYS}
            if constant:
                values[constant] = 1
            rows.append({"participant_id": f"p{p:03d}", "clip_id": clip_id, **values})
    return rows


def test_refit_without_responses_is_422(client, admin_headers):
    r = client.post("/api/v1/fits", headers=admin_headers)
    assert r.status_code == 422 and "no responses" in mapping_error(r)


def test_too_few_clips_for_the_features_is_422(client, admin_headers, engine, imported_clips):
    _insert(engine, _rows(imported_clips, 5))  # 4 clips cannot fit 5 slopes + intercept
    r = client.post("/api/v1/fits", headers=admin_headers)
    assert r.status_code == 422
    assert "5 features need at least 7 rated clips" in mapping_error(r)


def test_constant_target_is_422(client, admin_headers, engine, imported_clips):
    _insert(engine, _rows(imported_clips, 5, constant="timid"))
    body = {"behavior_features": ["v_nei"], "attention_features": ["v_nei"]}
    r = client.post("/api/v1/fits", json=body, headers=admin_headers)
    assert r.status_code == 422 and "['timid'] have the same rating" in mapping_error(r)


def test_constant_feature_is_422(
    client, admin_headers, engine, tmp_path, import_clips, write_manifest
):
    feats = _clip_features(8)
    for f in feats:
        f["v_avg"] = 20.0
    import_clips(write_manifest(tmp_path / "c", 8, features=feats))
    _insert(engine, _rows([f"clip-{i:03d}" for i in range(8)], 4))
    body = {"behavior_features": ["v_avg", "v_nei"], "attention_features": ["v_nei"]}
    r = client.post("/api/v1/fits", json=body, headers=admin_headers)
    assert r.status_code == 422 and "['v_avg'] are constant" in mapping_error(r)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"behavior_features": ["speed"]}, "unknown feature"),
        ({"behavior_features": "v_nei"}, "behavior_features"),
        ({"n_boot": -1}, "n_boot"),
        ({"alpha": 0.1}, "alpha"),
        ({"seed": -1}, "seed"),
        ({"behavior_threshold": float("nan")}, "behavior_threshold"),
    ],
)
def test_bad_fit_body_is_422_naming_the_field(client, admin_headers, body, message):
    # json.dumps, not the client's encoder: NaN must reach the server as the literal `NaN`.
    headers = admin_headers | {"Content-Type": "application/json"}
    r = client.post("/api/v1/fits", content=json.dumps(body), headers=headers)
    assert r.status_code == 422
    assert message in json.dumps(r.json()["detail"])


# --- concurrency ---------------------------------------------------------------------------


def test_concurrent_refits_store_two_complete_fits(engine, tmp_path, import_clips, write_manifest):
    import_clips(write_manifest(tmp_path / "c", 10, features=_clip_features(10, seed=2)))
    _insert(engine, _rows([f"clip-{i:03d}" for i in range(10)], 8, seed=4))
    params = FitParams(
        behavior_features=("v_nei", "v_avg"), attention_features=("v_nei",), n_boot=30
    )
    results: list[dict[str, Any]] = []
    errors: list[BaseException] = []
    barrier = threading.Barrier(3)

    def work() -> None:
        try:
            barrier.wait()
            with Session(engine, expire_on_commit=False) as session:
                results.append(service.refit(session, params=params))
        except BaseException as exc:  # collected and re-raised in the main thread
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert sorted(r["id"] for r in results) == sorted({r["id"] for r in results})
    with Session(engine) as session:
        assert session.scalar(select(func.count()).select_from(FitRow)) == 3
        for r in results:
            stored = session.get(FitRow, r["id"])
            assert stored is not None and stored.result == r
            names = session.scalars(select(FitFigure.name).where(FitFigure.fit_id == r["id"]))
            assert sorted(names) == ["lasso", "pca_attention", "pca_labels"]
    # Same data, same seed: the three fits agree number for number.
    strip = [{k: v for k, v in r.items() if k not in ("id", "created_at")} for r in results]
    assert strip[0] == strip[1] == strip[2]


def test_participants_failing_an_attention_check_are_left_out(
    client, admin_headers, engine, tmp_path, import_clips, write_manifest
):
    import_clips(write_manifest(tmp_path / "c", 8, features=_clip_features(8, seed=3)))
    rows = _rows([f"clip-{i:03d}" for i in range(8)], 5, seed=5)
    for r in rows:
        if r["participant_id"] == "p001" and r["clip_id"] == "clip-002":
            r |= {"check_value": 2, "check_answer": -1}  # failed the instructed item
        if r["participant_id"] == "p002" and r["clip_id"] == "clip-003":
            r |= {"check_value": -3, "check_answer": -3}  # passed
    _insert(engine, rows)
    body = {"behavior_features": ["v_nei"], "attention_features": ["v_nei"], "n_boot": 20}
    fit = client.post("/api/v1/fits", json=body, headers=admin_headers).json()
    assert fit["n_participants"] == 4 and fit["n_responses"] == 32
    assert fit["notes"]["n_excluded_participants"] == 1


def test_a_clip_with_a_non_numeric_feature_is_422_naming_it(
    client, admin_headers, engine, tmp_path, import_clips, write_manifest
):
    import_clips(write_manifest(tmp_path / "c", 8, features=_clip_features(8, seed=6)))
    _insert(engine, _rows([f"clip-{i:03d}" for i in range(8)], 3))
    with Session(engine) as session, session.begin():
        clip = session.get(Clip, "clip-004")
        clip.features = {**clip.features, "v_nei": "fast"}
    r = client.post("/api/v1/fits", headers=admin_headers)
    assert r.status_code == 422
    assert "clip 'clip-004': feature v_nei = 'fast' is not a number" in mapping_error(r)


def test_paper_model_rebased_on_the_imported_clips(
    client, admin_headers, tmp_path, import_clips, write_manifest
):
    r = client.get("/api/v1/models/paper-2018?scaling=clips", headers=admin_headers)
    assert r.status_code == 422 and "no clips are imported" in mapping_error(r)
    feats = _clip_features(21)
    for i, f in enumerate(feats):
        f["v_nei"] = float(i)  # 0..20: p5 = 1, p95 = 19
    import_clips(write_manifest(tmp_path / "c", 21, features=feats))
    r = client.get("/api/v1/models/paper-2018?scaling=clips", headers=admin_headers)
    assert r.status_code == 200
    payload = r.json()
    jsonschema.validate(payload, SCHEMA)
    assert payload["scaling"]["v_nei"]["p5"] == pytest.approx(1.0)
    assert payload["scaling"]["v_nei"]["p95"] == pytest.approx(19.0)
    assert payload["notes"]["scaling_reference"]["source"] == "the 21 imported clips"
    assert payload["behavior"]["coefficients"]["aggressive"][1] == 4.04
    bad = client.get("/api/v1/models/paper-2018?scaling=mine", headers=admin_headers)
    assert bad.status_code == 422
