"""Simulated raters take the survey over HTTP; with no noise their ratings are exactly the
model's predictions rounded and clipped, which a reader can recompute from the clip features."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS
from analysis.mapping import paper_2018, predict
from app.models import Clip, Participant, Response
from app.services.simulate import SimulationError, simulate_raters

RATING_KEYS = (*BEHAVIOR_KEYS, *ATTENTION_KEYS)


def _features(n: int, seed: int = 3) -> list[dict[str, float | None]]:
    # Spread each feature over its reference p5..p95 span and 30 % beyond, so some predicted
    # scores fall past the ends of the scales (clipping) and the rest spread across them.
    scaling = paper_2018().scaling
    rng = np.random.default_rng(seed)
    rows: list[dict[str, float | None]] = []
    for _ in range(n):
        rows.append(
            {
                k: float(scaling[k].p5 + (scaling[k].p95 - scaling[k].p5) * rng.uniform(-0.3, 1.3))
                for k in FEATURE_KEYS
            }
        )
    rows[0]["s_front"] = None  # no leader: the model's NaN rule applies
    return rows


@pytest.fixture
def server(live_server: Any, import_clips: Any, write_manifest: Any, tmp_path: Path) -> Any:
    import_clips(write_manifest(tmp_path / "clips", 6, features=_features(6), duration_s=15.0))
    return live_server(clips_per_participant=4, attention_checks=1)


def test_noise_free_raters_store_the_models_rounded_clipped_scores(
    server: Any, db_session: Session
) -> None:
    report = simulate_raters(server.url, 5, admin_token=server.admin_token, noise=0.0, workers=3)
    assert (report.participants, report.responses, report.completed) == (5, 20, 5)

    clips = db_session.scalars(select(Clip).order_by(Clip.clip_id)).all()
    features = pd.DataFrame(
        [
            {k: np.nan if c.features[k] is None else c.features[k] for k in FEATURE_KEYS}
            for c in clips
        ],
        index=[c.clip_id for c in clips],
    )
    prediction = predict(paper_2018(), features)
    expected = pd.concat([prediction.behavior, prediction.attention], axis=1)
    expected = np.clip(np.rint(expected), [-3] * 6 + [-2] * 4, [3] * 6 + [2] * 4).astype(int)
    rows = db_session.scalars(select(Response)).all()
    assert len(rows) == 20
    for row in rows:
        assert [getattr(row, k) for k in RATING_KEYS] == expected.loc[row.clip_id].tolist()
        assert row.watched_s == 15.0
        assert row.check_value is None or row.check_answer == row.check_value
    assert expected.abs().to_numpy().max() == 3  # the features do reach a scale end
    ids = {p.external_id for p in db_session.scalars(select(Participant))}
    assert ids == {f"sim-0-{i}" for i in range(5)}


def test_noise_is_seeded_and_stays_on_the_scales(server: Any, db_session: Session) -> None:
    simulate_raters(server.url, 4, admin_token=server.admin_token, noise=2.0, seed=11)
    rows = db_session.scalars(select(Response)).all()
    values = np.array([[getattr(r, k) for k in RATING_KEYS] for r in rows])
    assert values[:, :6].min() >= -3 and values[:, :6].max() <= 3
    assert values[:, 6:].min() >= -2 and values[:, 6:].max() <= 2
    assert len(np.unique(values[:, 0])) > 2  # noise of 2 points spreads the ratings


def test_wrong_admin_token_is_a_clear_error(server: Any) -> None:
    with pytest.raises(SimulationError, match="HTTP 401"):
        simulate_raters(server.url, 1, admin_token="wrong")


def test_cli_simulate_raters(server: Any, db_session: Session) -> None:
    from app.cli import cli

    result = CliRunner().invoke(
        cli,
        [
            "simulate-raters",
            "--url",
            server.url,
            "--participants",
            "3",
            "--noise",
            "0.3",
            "--seed",
            "2",
            "--admin-token",
            server.admin_token,
        ],
    )
    assert result.exit_code == 0, result.output
    assert "3 participants, 12 responses stored, 3 completed" in result.output
    assert len(db_session.scalars(select(Response)).all()) == 12
