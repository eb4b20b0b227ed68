"""The RISEE validation: vehicle matching, no leakage across folds, and a run on real scenarios.

RISEE: Wu, Chen, Wang, Chen, Meng, Shen, ITSC 2025, doi 10.1109/ITSC60802.2025.11423845
(CC BY 4.0), read from ../shared/data/risee.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from trackfactory import lane_centre, make_tracks, vehicle
from typer.testing import CliRunner

from analysis.validation import ValidationSettings, validate_risee
from analysis.validation.cv import (
    cluster_bootstrap,
    lasso_ols_oof,
    metrics,
    ols_oof,
    outer_folds,
)
from analysis.validation.groups import same_vehicle_pairs, scenario_groups, track_signatures
from analysis.validation.scenarios import most_interacting_actor, read_scenarios
from app.cli import cli


def _pearson(a, b) -> float:
    return float(np.corrcoef(a, b)[0, 1])


# --- the same physical vehicle in two scenarios ------------------------------------------------


def _car(vid: int, clock: float, *, lane: int = 2, x0: float = 0.0, brake_at: float | None = None,
         seconds: float = 12.0, fps: float = 10.0):  # fmt: skip
    """A car seen from a scenario whose clock starts ``clock`` seconds into the recording: at
    25 m/s from ``x0`` at recording time 0, optionally braking at 2.5 m/s² to 20 m/s from
    recording time ``brake_at``; only what the scenario's clock sees (t >= clock)."""
    t = np.arange(0.0, seconds, 1.0 / fps)
    v = np.full_like(t, 25.0)
    if brake_at is not None:
        v = np.where(t > brake_at, np.maximum(25.0 - 2.5 * (t - brake_at), 20.0), 25.0)
    x = x0 + 4.5 + np.concatenate(([0.0], np.cumsum(v[:-1]) / fps))
    seen = t >= clock - 1e-9
    frames = np.round((t[seen] - clock) * fps).astype(int)
    return vehicle(vid, frames, x=x[seen], y=np.full(frames.size, lane_centre(lane)))


def _matched(pairs: pd.DataFrame) -> set[tuple[int, int, int, int]]:
    cols = ("scenario_a", "vehicle_a", "scenario_b", "vehicle_b")
    return {tuple(int(v) for v in row) for row in pairs.loc[:, list(cols)].to_numpy()}


def test_same_vehicle_on_two_clocks_is_matched_and_groups_the_scenarios():
    # Scenario 1 starts 3 s into the recording, scenario 2 at 0: car 1 of scenario 1 is car 7
    # of scenario 2 (it brakes 7 s into the recording in both). Car 1 of scenario 3 is another
    # car at the same constant speed in car 2's lane, seen together for 65 m: too little to
    # tell apart from a replay, so not matched.
    s1 = make_tracks(_car(1, 3.0, brake_at=7.0), _car(2, 3.0, lane=3))
    s2 = make_tracks(_car(7, 0.0, brake_at=7.0), _car(8, 0.0, lane=1))
    s3 = make_tracks(_car(1, 0.0, lane=3, x0=40.0, seconds=4.0))
    pairs = same_vehicle_pairs(track_signatures({1: s1, 2: s2, 3: s3}))
    assert _matched(pairs) == {(1, 1, 2, 7)}
    row = pairs.iloc[0]
    assert row["offset_s"] == pytest.approx(3.0, abs=0.02) and row["lateral_rms_m"] < 1e-9
    groups = scenario_groups([1, 2, 3], pairs)
    assert groups.to_dict() == {1: 1, 2: 1, 3: 3}


def test_real_scenarios_share_vehicles_and_are_grouped(risee_dir: Path):
    tracks = read_scenarios(risee_dir, [1, 2, 3, 4, 5, 6])
    pairs = same_vehicle_pairs(track_signatures(tracks))
    found = _matched(pairs)
    # Scenario 1's ego (vehicle 1) is actor 12 of scenario 2 and actor 11 of scenario 3, its
    # actor 11 is actor 11 of scenario 2: one trajectory to millimetres on shifted clocks.
    assert {(1, 1, 2, 12), (1, 1, 3, 11), (1, 11, 2, 11)} <= found
    assert (pairs["lateral_rms_m"] <= 0.5).all() and (pairs["offset_sd_s"] <= 0.01).all()
    groups = scenario_groups(sorted(tracks), pairs)
    assert groups.to_dict() == {1: 1, 2: 1, 3: 1, 4: 4, 5: 4, 6: 4}
    mia, gap = most_interacting_actor(tracks[1], 1)
    assert mia in (11, 12) and 0 <= gap < 10


# --- no leakage across folds -------------------------------------------------------------------


def _noise(n: int, p: int, seed: int):
    rng = np.random.default_rng(seed)
    return pd.DataFrame(rng.normal(size=(n, p)), columns=[f"f{j}" for j in range(p)]), rng.normal(
        size=n
    )


def test_selection_inside_folds_finds_nothing_in_noise_where_outside_selection_would():
    # 60 scenarios, 200 pure-noise features: any honest out-of-fold r is near 0.
    x, y = _noise(60, 200, seed=1)
    w, g = np.ones(60), np.arange(60)
    folds = outer_folds(g, 10)
    pred, fits = lasso_ols_oof(x, y, w, g, folds)
    assert abs(_pearson(pred, y)) < 0.3
    # The leak the pipeline avoids: choosing features on all 60 rows, then cross-validating
    # only the OLS, finds "signal" in the same noise.
    top = x.corrwith(pd.Series(y)).abs().nlargest(5).index
    leaky = ols_oof(x[top], y, w, folds)
    assert _pearson(leaky, y) > 0.5
    assert all(set(f.selected) <= set(x.columns) for f in fits)


def test_grouped_folds_keep_a_vehicle_out_of_training_where_ungrouped_folds_leak():
    # 45 vehicles, each in two scenarios with the same features and rating (the worst case
    # of a shared vehicle); ratings are noise, so only leakage can predict them.
    x, y = _noise(45, 25, seed=2)
    x2, y2 = pd.concat([x, x], ignore_index=True), np.r_[y, y]
    vehicle_of = np.r_[np.arange(45), np.arange(45)]
    w = np.ones(90)
    grouped, _ = lasso_ols_oof(x2, y2, w, vehicle_of, outer_folds(vehicle_of, 5))
    # The same method with each scenario its own group (random fold labels): a vehicle's
    # twin is usually in the training fold, and the model has seen the answer.
    own = np.random.default_rng(0).permutation(90)
    ungrouped, _ = lasso_ols_oof(x2, y2, w, own, outer_folds(own, 5))
    assert abs(_pearson(grouped, y2)) < 0.3
    assert _pearson(ungrouped, y2) > 0.5
    for train, test in outer_folds(vehicle_of, 5):
        assert not set(vehicle_of[train]) & set(vehicle_of[test])


def test_scaling_and_imputation_come_from_the_training_fold_only():
    # One informative feature, undefined (NaN) in a third of the rows. Shifting the *test*
    # fold's values must not change what the model learnt from the training fold.
    rng = np.random.default_rng(3)
    f = rng.normal(size=120)
    y = 2 * f + rng.normal(0, 0.3, 120)
    f[::3] = np.nan
    x = pd.DataFrame({"ego_thw_min": f})
    folds = outer_folds(np.arange(120), 4)
    base = ols_oof(x, y, np.ones(120), folds)
    train, test = folds[0]
    shifted = x.copy()
    shifted.iloc[test, 0] = shifted.iloc[test, 0] + 100.0
    moved = ols_oof(shifted, y, np.ones(120), [folds[0]])
    # The same line applied to shifted inputs: predictions move by slope × 100 where defined.
    defined = test[np.isfinite(f[test])]
    slope = (moved[defined] - base[defined]) / 100.0
    np.testing.assert_allclose(slope, slope[0], rtol=1e-9)
    nan_rows = test[~np.isfinite(f[test])]
    np.testing.assert_allclose(moved[nan_rows], base[nan_rows], rtol=1e-12)  # training median


def test_cluster_bootstrap_pairs_models_on_the_same_draws():
    rng = np.random.default_rng(4)
    y = rng.normal(size=200)
    good, bad = y + rng.normal(0, 0.5, 200), y + rng.normal(0, 2.0, 200)
    groups = np.repeat(np.arange(50), 4)
    intervals, diff = cluster_bootstrap(
        y, {"good": good, "bad": bad}, groups, pairs=[("good", "bad")], n_boot=500, seed=0
    )
    r_good = metrics(y, good)["pearson_r"]
    assert intervals["good"][0] < r_good < intervals["good"][1]
    d = diff["good - bad"]
    assert d["estimate"] == pytest.approx(r_good - metrics(y, bad)["pearson_r"])
    assert 0 < d["low"] < d["estimate"] < d["high"] and d["p_le_0"] == 0.0


# --- the whole validation on a few real scenarios ---------------------------------------------


def test_validate_a_few_real_scenarios_through_the_cli(risee_dir: Path, tmp_path: Path):
    out = tmp_path / "val"
    args = ["validate", "risee", str(risee_dir), "--out", str(out), "--scenarios", "1-24"]
    result = CliRunner().invoke(cli, [*args, "--n-splits", "4", "--n-boot", "200"])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["data"]["n_scenarios"] == 24 and "Wu, X." in report["data"]["citation"]
    models = report["models"]
    assert set(models) >= {"paper", "extended", "ttc", "dnda", "zero_shot"}
    for m in models.values():
        lo, hi = m["pearson_r_ci95"]
        assert -1 <= lo <= hi <= 1 and {"pearson_r", "spearman_rho", "mae"} <= set(m)
    assert models["extended"]["selected_features"]  # frequencies over folds
    assert all(0 < v <= 1 for v in models["extended"]["selected_features"].values())
    assert {"extended - ttc", "extended - dnda", "paper - ttc", "paper - dnda"} <= set(
        report["differences"]
    )
    pred = pd.read_csv(out / "predictions.csv")
    assert list(pred.columns[:3]) == ["scenario", "group", "observed"]
    assert len(pred) == 24 and pred[["paper", "extended", "ttc", "dnda"]].notna().all().all()
    ratings = pd.read_csv(risee_dir / "ratings.csv").set_index("scenario")
    np.testing.assert_allclose(pred["observed"], ratings.loc[pred["scenario"], "sub_avg"])
    assert (out / "validation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "target (extended r >= 0.72" in result.stderr


def test_validation_folds_never_split_a_group(risee_dir: Path):
    res = validate_risee(
        risee_dir, scenarios=range(1, 25), settings=ValidationSettings(n_splits=4, n_boot=50)
    )
    groups = res.table["group"].to_numpy()
    for train, test in outer_folds(groups, 4):
        assert not set(groups[train]) & set(groups[test])
    assert res.report["data"]["n_groups"] == len(set(groups)) < 24


@pytest.mark.parametrize("method", ["lasso_ols", "ridge", "elastic_net"])
def test_validate_a_few_scenarios_with_each_method(risee_dir: Path, method: str):
    settings = ValidationSettings(n_splits=4, n_boot=50, method=method)
    res = validate_risee(risee_dir, scenarios=range(1, 25), settings=settings)
    report = res.report
    assert report["settings"]["method"] == method
    assert report["primary_model"] == "perceived_ridge"
    primary = report["models"]["perceived_ridge"]
    assert primary["method"] == "ridge" and primary["transforms"] == "declared"
    assert {"perceived_ridge - dnda", "perceived_ridge - ttc"} <= set(report["differences"])
    assert res.predictions[["paper", "extended", "perceived_ridge"]].notna().all().all()
    for name in ("paper", "extended"):
        assert -1 <= report["models"][name]["pearson_r"] <= 1
    with pytest.raises(ValueError, match="method must be one of"):
        ValidationSettings(method="lasso")
