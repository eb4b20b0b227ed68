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
from app.models import Clip, Participant
from app.models import ResponseRow as Response
from app.services.simulate import RaterSimulationError, simulate_raters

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
    with pytest.raises(RaterSimulationError, match="HTTP 401"):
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


# --- answer_from="type": style-perceiving raters -------------------------------------------


def _types_table(vehicle_ids: list[int]) -> pd.DataFrame:
    """A .types.csv-style table for the conftest manifest's targets (ids 100, 101, ...)."""
    kinds = ["aggressive", "careful", "timid", "weaving"]
    rows = []
    for i, vid in enumerate(vehicle_ids):
        kind = kinds[i % 4]
        rows.append(
            {
                "vehicle_id": vid,
                "driver_type": kind,
                "tau": {"aggressive": 0.6, "careful": 1.0, "timid": 2.0, "weaving": 1.2}[kind],
                "sigma": {"aggressive": 0.2, "careful": 0.3, "timid": 0.2, "weaving": 0.5}[kind],
                # each near its type's nominal desired speed (1.25, 1.0, 0.75, 1.0)
                "speed_factor_drawn": {"aggressive": 1.25, "timid": 0.75}.get(kind, 1.0) + 0.01 * i,
                "weave_amplitude_m": 0.7 if kind == "weaving" else 0.0,
            }
        )
    return pd.DataFrame(rows)


def _feature_code_that_must_not_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """Replace every path from features to ratings by one that fails if it is used."""
    import analysis.features
    import analysis.mapping
    import app.services.simulate as simulate

    def forbidden(*_args: Any, **_kwargs: Any) -> Any:
        raise AssertionError("type-mode raters used the feature code")

    monkeypatch.setattr(analysis.features, "compute_features", forbidden)
    monkeypatch.setattr(analysis.mapping, "predict", forbidden)
    monkeypatch.setattr(analysis.mapping, "paper_2018", forbidden)
    monkeypatch.setattr(simulate, "model_ratings", forbidden)


def test_type_mode_answers_come_from_driver_types_not_features(
    server: Any, db_session: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No leak: with the feature code replaced by code that fails, every stored answer is the
    perception model's answer, recomputed here from the driver-types table alone."""
    from analysis.simulation.perception import PerceptionModel, answer, draw_raters
    from analysis.simulation.perception import expected_ratings as perceived
    from app.services.simulate import answer_seed

    clips = db_session.scalars(select(Clip).order_by(Clip.clip_id)).all()
    types = _types_table([c.vehicle_id for c in clips])
    perception = PerceptionModel(inattentive_share=0.3)
    _feature_code_that_must_not_run(monkeypatch)
    report = simulate_raters(
        server.url,
        8,
        admin_token=server.admin_token,
        answer_from="type",
        types=types,
        perception=perception,
        seed=4,
    )
    assert (report.participants, report.responses) == (8, 32)

    expected = perceived(types, perception)
    raters = draw_raters(8, seed=4, model=perception)
    vehicle = {c.clip_id: c.vehicle_id for c in clips}
    index = {
        p.id: int(p.external_id.split("-")[-1]) for p in db_session.scalars(select(Participant))
    }
    rows = db_session.scalars(select(Response)).all()
    assert len(rows) == 32
    for row in rows:
        i = index[row.participant_id]
        want, check = answer(
            raters[i],
            expected.loc[vehicle[row.clip_id]].to_numpy(),
            np.random.default_rng(answer_seed(4, i, row.clip_id)),
            instructed_value=row.check_value,
            model=perception,
        )
        assert [getattr(row, k) for k in RATING_KEYS] == want.tolist()
        assert row.check_answer == check
    inattentive = [r.index for r in raters if r.inattentive]
    assert inattentive, "the seed should draw some inattentive raters at a 30 % share"


def test_type_mode_separates_aggressive_from_timid_targets(
    server: Any, db_session: Session
) -> None:
    clips = db_session.scalars(select(Clip).order_by(Clip.clip_id)).all()
    types = _types_table([c.vehicle_id for c in clips])
    simulate_raters(
        server.url, 30, admin_token=server.admin_token, answer_from="type", types=types, seed=1
    )
    kind = dict(zip(types["vehicle_id"], types["driver_type"], strict=True))
    vehicle = {c.clip_id: c.vehicle_id for c in clips}
    rows = pd.DataFrame(
        [
            {"kind": kind[vehicle[r.clip_id]], "aggressive": r.aggressive, "timid": r.timid}
            for r in db_session.scalars(select(Response))
        ]
    )
    means = rows.groupby("kind").mean()
    assert means.loc["aggressive", "aggressive"] > means.loc["timid", "aggressive"] + 1.5
    assert means.loc["timid", "timid"] > means.loc["aggressive", "timid"] + 1.5


def test_type_mode_names_a_clip_whose_target_has_no_type(server: Any) -> None:
    with pytest.raises(RaterSimulationError, match=r"clip 'clip-00\d': its target vehicle 10\d"):
        simulate_raters(
            server.url,
            1,
            admin_token=server.admin_token,
            answer_from="type",
            types=_types_table([100, 101]),  # the server has six clips, 100..105
        )


def test_cli_type_mode_needs_a_types_file(server: Any, tmp_path: Path) -> None:
    from app.cli import cli

    base = ["simulate-raters", "--url", server.url, "--participants", "2"]
    base += ["--admin-token", server.admin_token, "--answer-from", "type"]
    result = CliRunner().invoke(cli, base)
    assert result.exit_code == 2
    assert "--answer-from type needs --types" in result.output
    path = tmp_path / "t.types.csv"
    _types_table(list(range(100, 106))).to_csv(path, index=False)
    result = CliRunner().invoke(cli, [*base, "--types", str(path)])
    assert result.exit_code == 0, result.output
    assert "2 participants, 8 responses stored, 2 completed" in result.output
