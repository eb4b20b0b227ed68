"""TDBM_ASSIGNMENT=adaptive through the app: the rule's picks, its inputs, the fallback, and
the mode recorded on participants, exports, fits and the dashboard (both backends)."""

from __future__ import annotations

import csv
import io
import logging
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS
from analysis.mapping.assignment import AdaptiveRule, choose_adaptive, design_rows
from analysis.mapping.record import FitParams
from app.main import create_app
from app.models import Assignment, FitRow, Participant
from tests.app.test_survey_api import answer, start

N_CLIPS = 12
PAPER_BEHAVIOR = tuple(FitParams().behavior_features or ())
#: No random share and no floor: the picks are the criterion's alone, so a test can predict them.
PURE = {"adaptive_random_share": 0.0, "adaptive_min_per_clip": 0, "adaptive_max_load_ratio": 1e6}


def _features(n: int, seed: int = 3) -> list[dict[str, float | None]]:
    rng = np.random.default_rng(seed)
    return [
        {k: float(v) for k, v in zip(FEATURE_KEYS, rng.normal(size=10), strict=True)}
        for _ in range(n)
    ]


@pytest.fixture
def clips(
    tmp_path: Path, import_clips: Callable[[Path], Any], write_manifest: Callable[..., Path]
) -> list[dict[str, float | None]]:
    feats = _features(N_CLIPS)
    import_clips(write_manifest(tmp_path / "clips", N_CLIPS, features=feats))
    return feats


@pytest.fixture
def adaptive(make_settings: Callable[..., Any], clips: Any) -> Iterator[TestClient]:
    app = create_app(make_settings(assignment="adaptive", clips_per_participant=4, **PURE))
    with TestClient(app, base_url="https://testserver") as client:
        yield client


def _assigned(session: Session, pid: str) -> list[str]:
    session.commit()  # a fresh snapshot
    return list(
        session.scalars(
            select(Assignment.clip_id)
            .where(Assignment.participant_id == pid)
            .order_by(Assignment.position)
        )
    )


def _expected(
    feats: list[dict[str, float | None]], keys: tuple[str, ...], loads: np.ndarray, seed: int
) -> list[str]:
    raw = np.array([[f[k] for k in keys] for f in feats], dtype=float)
    rule = AdaptiveRule(random_share=0.0, min_per_clip=0, max_load_ratio=1e6)
    picked = choose_adaptive(design_rows(raw, keys), loads, 4, rule, np.random.default_rng(seed))
    return [f"clip-{i:03d}" for i in picked]


def test_adaptive_start_assigns_the_rules_picks_from_the_stored_loads(
    adaptive: TestClient, clips: list[dict[str, float | None]], db_session: Session
) -> None:
    loads = np.zeros(N_CLIPS)
    for _ in range(3):  # each start sees the holds of the ones before
        pid, _, total = start(adaptive)
        participant = db_session.get(Participant, pid)
        assert participant is not None and participant.assignment_mode == "adaptive"
        assert total == 4
        got = _assigned(db_session, pid)
        assert got == _expected(clips, PAPER_BEHAVIOR, loads, participant.seed)
        loads[[int(c.split("-")[1]) for c in got]] += 1


def test_adaptive_start_follows_the_latest_fits_behaviour_features(
    adaptive: TestClient, clips: list[dict[str, float | None]], db_session: Session
) -> None:
    db_session.add(
        FitRow(
            n_responses=0,
            n_participants=0,
            n_clips=0,
            params={},
            result={"behavior": {"features": ["v_avg", "s_front"]}},
        )
    )
    db_session.commit()
    pid, _, _ = start(adaptive)
    participant = db_session.get(Participant, pid)
    assert participant is not None
    expected = _expected(clips, ("v_avg", "s_front"), np.zeros(N_CLIPS), participant.seed)
    assert _assigned(db_session, pid) == expected
    # ... and not what the paper's five features would have chosen (the test can fail).
    assert expected != _expected(clips, PAPER_BEHAVIOR, np.zeros(N_CLIPS), participant.seed)


def test_adaptive_falls_back_to_balanced_when_a_model_feature_is_undefined(
    make_settings: Callable[..., Any],
    tmp_path: Path,
    import_clips: Callable[[Path], Any],
    write_manifest: Callable[..., Path],
    db_session: Session,
    caplog: pytest.LogCaptureFixture,
) -> None:
    feats = [{**f, "s_center": None} for f in _features(N_CLIPS)]  # e.g. no lateral positions
    import_clips(write_manifest(tmp_path / "clips", N_CLIPS, features=feats))
    app = create_app(make_settings(assignment="adaptive", clips_per_participant=4))
    with (
        TestClient(app, base_url="https://testserver") as client,
        caplog.at_level(logging.WARNING, logger="tdbm.assignment"),
    ):
        pid, _, total = start(client)
    participant = db_session.get(Participant, pid)
    assert participant is not None and participant.assignment_mode == "balanced"
    assert total == 4 and len(set(_assigned(db_session, pid))) == 4
    assert "s_center" in caplog.text and "fell back to balanced" in caplog.text


def test_balanced_mode_records_balanced(
    client: TestClient, imported_clips: list[str], db_session: Session
) -> None:
    pid, _, _ = start(client)
    participant = db_session.get(Participant, pid)
    assert participant is not None and participant.assignment_mode == "balanced"


def _rate_everything(client: TestClient, people: int) -> None:
    rng = np.random.default_rng(0)
    for _ in range(people):
        pid, auth, total = start(client)
        for _ in range(total):
            clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()
            body = answer(
                pid,
                clip["clip_id"],
                behavior={
                    k: int(v) for k, v in zip(BEHAVIOR_KEYS, rng.integers(-3, 4, 6), strict=True)
                },
                attention={
                    k: int(v) for k, v in zip(ATTENTION_KEYS, rng.integers(-2, 3, 4), strict=True)
                },
            )
            r = client.post("/api/v1/responses", json=body, headers=auth)
            assert r.status_code == 201, r.text


def test_mode_reaches_exports_fits_and_dashboard(
    adaptive: TestClient, admin_headers: dict[str, str]
) -> None:
    _rate_everything(adaptive, 6)
    r = adaptive.get("/api/v1/responses?format=csv", headers=admin_headers)
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 24 and {row["assignment_mode"] for row in rows} == {"adaptive"}

    fit = adaptive.post(
        "/api/v1/fits",
        json={
            "behavior_features": ["v_avg", "s_front"],
            "attention_features": ["v_avg"],
            "n_boot": 30,
        },
        headers=admin_headers,
    )
    assert fit.status_code == 201, fit.text
    assert fit.json()["notes"]["assignment_modes"] == {"adaptive": 24}

    page = adaptive.get("/dashboard", headers=admin_headers)
    assert page.status_code == 200
    soup = BeautifulSoup(page.text, "html.parser")
    assert soup.select_one("#assignment-mode").get_text(strip=True) == "adaptive"
    assert soup.select_one("#assignment-participants").get_text(strip=True) == "adaptive 6"
    low, median, high = soup.select_one("#assignment-ratings").get_text(strip=True).split(" / ")
    assert int(low) + int(high) > 0 and int(low) <= float(median) <= int(high)
    width = float(soup.select_one("#assignment-width").get_text(strip=True))
    intervals = fit.json()["bootstrap"]["behavior"]
    expected = np.mean(
        [h - lo for b in intervals.values() for lo, h in zip(b["low"], b["high"], strict=True)]
    )
    assert width == pytest.approx(expected, abs=5e-4)
