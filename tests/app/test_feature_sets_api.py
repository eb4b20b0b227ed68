"""Feature sets through the app: POST /fits on the extended set, the clip export, refusals."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from fastapi.testclient import TestClient

import analysis.mapping as mapping
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, EXTENDED_KEYS, FEATURE_KEYS, FEATURE_SETS
from app.main import create_app

SCHEMA = json.loads((Path(mapping.__file__).with_name("fit.schema.json")).read_text())
N_CLIPS = 14


def _features(n: int, *, extended: bool) -> list[dict[str, float | None]]:
    rng = np.random.default_rng(3)
    keys = FEATURE_SETS["extended" if extended else "paper"]
    return [
        {k: float(v) for k, v in zip(keys, rng.random(len(keys)) * 4, strict=True)}
        for _ in range(n)
    ]


def _survey(client: TestClient, features: dict[str, dict[str, float | None]], n: int) -> None:
    """Raters who find short headways threatening (plus seeded noise)."""
    rng = np.random.default_rng(0)
    for _ in range(n):
        created = client.post("/api/v1/participants", json={}).json()
        auth = {"Authorization": f"Bearer {created['token']}"}
        pid = created["participant_id"]
        while (
            nxt := client.get(f"/api/v1/participants/{pid}/next", headers=auth)
        ).status_code == 200:
            clip = nxt.json()["clip_id"]
            risk = 1.5 * (2.0 - features[clip]["thw_min"]) + rng.normal(0, 0.5)
            signs = np.array([1, 1, 1, -1, -1, -1])
            behavior = np.clip(np.round(signs * risk), -3, 3).astype(int).tolist()
            attention = np.clip(np.round(0.5 * risk + rng.normal(0, 0.5, 4)), -2, 2).astype(int)
            body = {
                "participant_id": pid,
                "clip_id": clip,
                "watched_s": 15.0,
                "behavior": dict(zip(BEHAVIOR_KEYS, behavior, strict=True)),
                "attention": dict(zip(ATTENTION_KEYS, attention.tolist(), strict=True)),
            }
            assert client.post("/api/v1/responses", json=body, headers=auth).status_code == 201


@pytest.fixture
def extended_client(
    make_settings: Callable[..., Any],
    tmp_path: Path,
    import_clips: Callable[[Path], Any],
    write_manifest: Callable[..., Path],
):
    feats = _features(N_CLIPS, extended=True)
    import_clips(write_manifest(tmp_path / "clips", N_CLIPS, features=feats))
    with TestClient(
        create_app(make_settings(clips_per_participant=7)), base_url="https://testserver"
    ) as c:
        yield c, {f"clip-{i:03d}": f for i, f in enumerate(feats)}


def test_refit_on_the_extended_set_names_it_and_recovers_headway(extended_client, admin_headers):
    client, feats = extended_client
    _survey(client, feats, 20)
    body = {
        "feature_set": "extended",
        "behavior_features": ["thw_min", "v_avg"],
        "attention_features": ["thw_min"],
        "n_boot": 20,
        "transforms": "linear",  # thw_min as it is: the slope's sign is that of the headway
    }
    r = client.post("/api/v1/fits", json=body, headers=admin_headers)
    assert r.status_code == 201, r.text
    fit = r.json()
    jsonschema.validate(fit, SCHEMA)
    assert fit["feature_set"] == "extended" and fit["params"]["feature_set"] == "extended"
    assert set(fit["lasso_log10_alpha"]["aggressive"]) == set(FEATURE_SETS["extended"])
    assert set(fit["scaling"]) == set(FEATURE_SETS["extended"])
    # The raters' rule: a short minimum headway makes a driver aggressive, not careful.
    thw = fit["behavior"]["features"].index("thw_min")
    assert fit["behavior"]["coefficients"]["aggressive"][thw] < -1.0
    assert fit["behavior"]["coefficients"]["careful"][thw] > 1.0
    # With the declared transform (the default) thw_min enters as 1 / thw: the signs turn.
    inverse = client.post(
        "/api/v1/fits", json={**body, "transforms": "declared"}, headers=admin_headers
    ).json()
    assert inverse["scaling"]["thw_min"]["transform"] == "inverse"
    assert inverse["behavior"]["coefficients"]["aggressive"][thw] > 1.0
    assert inverse["behavior"]["coefficients"]["careful"][thw] < -1.0
    listed = client.get("/api/v1/fits", headers=admin_headers).json()
    assert listed[0]["feature_set"] == "extended"
    # The default stays the paper's set.
    paper = client.post("/api/v1/fits", json={"n_boot": 0}, headers=admin_headers).json()
    assert paper["feature_set"] == "paper" and set(paper["scaling"]) == set(FEATURE_KEYS)


def test_extended_feature_outside_the_paper_set_is_refused(extended_client, admin_headers):
    client, feats = extended_client
    _survey(client, feats, 4)
    r = client.post("/api/v1/fits", json={"behavior_features": ["thw_min"]}, headers=admin_headers)
    assert r.status_code == 422
    assert "feature_set 'extended'" in r.json()["detail"][0]["msg"]
    r = client.post("/api/v1/fits", json={"feature_set": "all"}, headers=admin_headers)
    assert r.status_code == 422


def test_clip_export_shows_the_asked_set(extended_client, admin_headers):
    client, _ = extended_client
    paper = client.get("/api/v1/clips", headers=admin_headers).json()
    assert set(paper[0]["features"]) == set(FEATURE_KEYS)
    ext = client.get("/api/v1/clips?feature_set=extended", headers=admin_headers).json()
    assert set(ext[0]["features"]) == set(FEATURE_SETS["extended"])
    assert all(ext[0]["features"][k] is not None for k in EXTENDED_KEYS)


def test_extended_fit_on_clips_without_extended_features_says_why(
    make_settings, tmp_path, import_clips, write_manifest, admin_headers
):
    feats = _features(N_CLIPS, extended=False)
    import_clips(write_manifest(tmp_path / "clips", N_CLIPS, features=feats))
    with TestClient(
        create_app(make_settings(clips_per_participant=7)), base_url="https://testserver"
    ) as client:
        created = client.post("/api/v1/participants", json={}).json()
        auth = {"Authorization": f"Bearer {created['token']}"}
        clip = client.get(f"/api/v1/participants/{created['participant_id']}/next", headers=auth)
        body = {
            "participant_id": created["participant_id"],
            "clip_id": clip.json()["clip_id"],
            "watched_s": 15.0,
            "behavior": dict.fromkeys(BEHAVIOR_KEYS, 1),
            "attention": dict.fromkeys(ATTENTION_KEYS, 0),
        }
        assert client.post("/api/v1/responses", json=body, headers=auth).status_code == 201
        r = client.post("/api/v1/fits", json={"feature_set": "extended"}, headers=admin_headers)
        assert r.status_code == 422
        assert "have no 'extended' features in their manifest" in r.json()["detail"][0]["msg"]
