"""``tdbm fit`` offline: from exported files and from the database."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pandas as pd
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session
from typer.testing import CliRunner

import analysis.mapping as mapping
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from analysis.mapping import FitParams, fit_tdbm
from app.cli import cli
from app.models import FitRow, Participant
from app.models import ResponseRow as Response
from app.services.fitting import manifest_features
from app.settings import get_settings

SCHEMA = json.loads((Path(mapping.__file__).with_name("fit.schema.json")).read_text())
FEATURES = ["v_nei", "v_avg"]


def _responses(
    clip_ids: list[str], features: pd.DataFrame, n_participants: int, seed: int = 0
) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    by_clip = features.set_index("clip_id")
    for p in range(n_participants):
        for clip_id in clip_ids:
            risk = by_clip.loc[clip_id, "v_nei"]
            b = np.clip(
                np.round(np.array([1, 1, 1, -1, -1, -1]) * risk + rng.normal(0, 0.8, 6)), -3, 3
            )
            a = np.clip(np.round(0.5 * risk + rng.normal(0, 0.6, 4)), -2, 2)
            rows.append(
                {
                    "participant_id": f"p{p:03d}",
                    "clip_id": clip_id,
                    **dict(zip(BEHAVIOR_KEYS, b.astype(int).tolist(), strict=True)),
                    **dict(zip(ATTENTION_KEYS, a.astype(int).tolist(), strict=True)),
                }
            )
    out = pd.DataFrame(rows)
    out.insert(0, "response_id", np.arange(1, len(out) + 1))
    return out


def _run(*args: str) -> Any:
    return CliRunner().invoke(cli, ["fit", *args])


def test_fit_from_exported_files(tmp_path, write_manifest):
    manifest = write_manifest(tmp_path / "clips", 10)
    feats = manifest_features(manifest)
    responses = _responses(feats.clip_id.tolist(), feats, 9)
    # As GET /responses?format=csv writes it: p008 failed an attention check, so is left out.
    passed = np.where(responses.participant_id == "p008", "False", "")
    passed[0] = "True"
    csv = tmp_path / "responses.csv"
    responses.assign(attention_check_passed=passed).to_csv(csv, index=False)
    responses = responses[responses.participant_id != "p008"]
    out, figs = tmp_path / "fit.json", tmp_path / "figs"
    result = _run(
        "--responses",
        str(csv),
        "--manifest",
        str(manifest),
        "--out",
        str(out),
        "--figures",
        str(figs),
        "--behavior-features",
        ",".join(FEATURES),
        "--attention-features",
        "v_nei",
        "--n-boot",
        "50",
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(out.read_text())
    jsonschema.validate(payload, SCHEMA)
    want = fit_tdbm(
        responses,
        feats,
        FitParams(behavior_features=tuple(FEATURES), attention_features=("v_nei",), n_boot=50),
    )
    np.testing.assert_allclose(
        [payload["behavior"]["coefficients"][k] for k in BEHAVIOR_KEYS], want.behavior.matrix
    )
    assert sorted(p.name for p in figs.iterdir()) == [
        "lasso.png",
        "pca_attention.png",
        "pca_labels.png",
    ]
    assert "leave-1-out" in result.output
    assert payload["n_participants"] == 8 and payload["notes"]["n_excluded_participants"] == 1


def _insert(engine: Any, responses: pd.DataFrame) -> None:
    with Session(engine) as session, session.begin():
        for pid in sorted(responses.participant_id.unique()):
            session.add(
                Participant(
                    id=pid, token_hash="0" * 64, completion_code="C", platform="api", seed=0
                )
            )
        session.flush()
        session.add_all(
            Response(watched_s=15.0, **r)
            for r in responses.drop(columns="response_id").to_dict("records")
        )


@pytest.fixture
def database_env(db_url: str, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("TDBM_DATABASE_URL", db_url)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_fit_from_the_database_stores_it(
    engine, database_env, tmp_path, write_manifest, import_clips
):
    manifest = write_manifest(tmp_path / "clips", 10)
    import_clips(manifest)
    feats = manifest_features(manifest)
    _insert(engine, _responses(feats.clip_id.tolist(), feats, 6))
    out = tmp_path / "fit.json"
    result = _run(
        "--out",
        str(out),
        "--behavior-features",
        ",".join(FEATURES),
        "--attention-features",
        "v_nei",
        "--n-boot",
        "20",
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(out.read_text())
    jsonschema.validate(payload, SCHEMA)
    with Session(engine) as session:
        stored = session.get(FitRow, payload["id"])
        assert stored is not None and stored.result == payload
        assert stored.n_responses == 60
    result = _run("--no-store", "--behavior-features", "v_nei", "--attention-features", "v_nei")
    assert result.exit_code == 0, result.output
    with Session(engine) as session:
        assert session.scalar(select(func.count()).select_from(FitRow)) == 1


def test_fit_errors_are_one_line(engine, database_env, tmp_path):
    result = _run("--responses", str(tmp_path / "r.csv"))
    assert result.exit_code == 2 and "go together" in result.output
    result = _run("--behavior-features", "speed")
    assert result.exit_code == 2 and "unknown feature" in result.output
    result = _run()
    assert result.exit_code == 2 and "error: no responses are stored yet" in result.output


def test_fit_without_a_database_says_what_to_do(tmp_path, monkeypatch):
    missing = tmp_path / "none.db"
    monkeypatch.setenv("TDBM_DATABASE_URL", f"sqlite:///{missing}")
    get_settings.cache_clear()
    try:
        result = _run()
    finally:
        get_settings.cache_clear()
    assert result.exit_code == 2
    assert f"no database at {missing}" in result.output and "tdbm db upgrade" in result.output
    assert not missing.exists()


def test_fit_from_files_with_a_penalised_method(tmp_path, write_manifest):
    manifest = write_manifest(tmp_path / "clips", 10)
    feats = manifest_features(manifest)
    responses = _responses(feats.clip_id.tolist(), feats, 9)
    csv = tmp_path / "responses.csv"
    responses.to_csv(csv, index=False)
    out = tmp_path / "fit.json"
    args = ["--responses", str(csv), "--manifest", str(manifest), "--out", str(out)]
    result = _run(*args, "--behavior-features", ",".join(FEATURES), "--method", "ridge")
    assert result.exit_code == 0, result.output
    payload = json.loads(out.read_text())
    jsonschema.validate(payload, SCHEMA)
    assert payload["params"]["method"] == "ridge" and payload["bootstrap"] is None
    want = fit_tdbm(responses, feats, FitParams(behavior_features=tuple(FEATURES), method="ridge"))
    np.testing.assert_allclose(
        [payload["behavior"]["coefficients"][k] for k in BEHAVIOR_KEYS], want.behavior.matrix
    )
    bad = _run(*args, "--method", "lasso")
    assert bad.exit_code != 0 and "method must be one of" in bad.output
