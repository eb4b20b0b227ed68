"""Feature transforms, clipped scaling, short-window shrinkage and the penalised mapping methods."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pytest

from analysis import mapping
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_SETS, FEATURE_TRANSFORMS
from analysis.mapping import Fit, FitParams, LinearMap, MappingError, fit_tdbm, paper_2018, predict
from analysis.mapping.penalised import fit_penalised
from analysis.mapping.scaling import (
    INVERSE_FLOOR_S,
    LOG_FLOOR_M,
    SCALED_CLIP,
    FeatureScaling,
    percentile_scaling,
    shrink_rates,
    transform_values,
)
from analysis.navigation.scores import scores_from_histories

SCHEMA = json.loads((Path(mapping.__file__).with_name("fit.schema.json")).read_text())
STUDY_FITS = Path(__file__).resolve().parents[2] / "analysis" / "navigation" / "data"
EXTENDED = FEATURE_SETS["extended"]


def test_transforms_in_closed_form():
    x = np.array([[2.0, np.e], [0.0, 0.0], [np.nan, np.nan]])
    got = transform_values(x, ["inverse", "log"])
    np.testing.assert_allclose(got[:, 0], [0.5, 1 / INVERSE_FLOOR_S, 0.0])  # no leader: 0
    np.testing.assert_allclose(got[:2, 1], [1.0, np.log(LOG_FLOOR_M)])
    assert np.isnan(got[2, 1])  # a missing gap stays missing: imputed "far" by its rule
    assert FEATURE_TRANSFORMS["ttc_min"] == "inverse" and FEATURE_TRANSFORMS["d_nei_min"] == "log"
    assert all(k not in FEATURE_TRANSFORMS for k in FEATURE_SETS["paper"])  # the paper's: linear


def test_percentiles_are_of_the_transformed_values():
    ttc = np.array([[1.0], [2.0], [4.0], [8.0], [np.nan]])
    s = percentile_scaling(ttc, ["ttc_min"], transforms={"ttc_min": "inverse"})["ttc_min"]
    inv = np.array([1.0, 0.5, 0.25, 0.125, 0.0])
    assert s.transform == "inverse"
    assert s.p5 == pytest.approx(np.percentile(inv, 5)) and s.p95 == pytest.approx(
        np.percentile(inv, 95)
    )


def synthetic_survey(seed: int = 0, n_clips: int = 40):
    rng = np.random.default_rng(seed)
    feats = pd.DataFrame(rng.gamma(2.0, 2.0, size=(n_clips, len(EXTENDED))), columns=EXTENDED)
    feats["clip_id"] = [f"c{i}" for i in range(n_clips)]
    rows = []
    for p in range(30):
        for c in rng.choice(n_clips, 10, replace=False):
            risk = 1.0 / feats.loc[c, "ttc_min"] * 4 + feats.loc[c, "v_nei"] / 4 - 1.5
            row = {"participant_id": p, "clip_id": f"c{c}"}
            for k in BEHAVIOR_KEYS:
                row[k] = int(np.clip(round(risk + rng.normal(0, 0.7)), -3, 3))
            for k in ATTENTION_KEYS:
                row[k] = int(np.clip(round(risk / 2 + rng.normal(0, 0.7)), -2, 2))
            rows.append(row)
    return pd.DataFrame(rows), feats


def test_transforms_round_trip_through_the_fit_json():
    responses, feats = synthetic_survey()
    params = FitParams(
        feature_set="extended", behavior_features=("ttc_min", "v_nei", "d_nei_min"), n_boot=10
    )
    fit = fit_tdbm(responses, feats, params)
    payload = json.loads(json.dumps(fit.to_dict()))
    jsonschema.validate(payload, SCHEMA)
    assert payload["transforms"]["ttc_min"] == "inverse"
    assert payload["scaling"]["d_nei_min"]["transform"] == "log"
    assert payload["scaling"]["v_nei"]["transform"] == "linear"
    assert payload["scaled_clip"] == list(SCALED_CLIP)
    back = Fit.from_dict(payload)
    assert back.params is not None and back.params.transforms == "declared"
    table = feats.iloc[:8]
    np.testing.assert_allclose(predict(back, table).s_tdbm, predict(fit, table).s_tdbm)
    # The same survey fitted linearly: a different fit, so the transform is really applied.
    linear = fit_tdbm(responses, feats, FitParams(**{**params.to_dict(), "transforms": "linear"}))
    assert linear.scaled_clip is None and linear.scaling["ttc_min"].transform == "linear"
    assert not np.allclose(linear.behavior.matrix, fit.behavior.matrix)


def test_an_old_fit_loads_as_linear_and_scores_as_before():
    payload = json.loads((STUDY_FITS / "fit_extended_study.json").read_text())
    assert "transforms" not in payload and "transform" not in payload["scaling"]["thw_mean"]
    fit = Fit.from_dict(payload)
    assert {s.transform for s in fit.scaling.values()} == {"linear"}
    assert fit.scaled_clip is None and fit.rate_min_window_s is None
    assert fit.params is not None and fit.params.method == "lasso_ols"
    assert fit.params.transforms == "linear"
    # Scores by hand: (f - p5) / (p95 - p5), no transform, no clip, then eq. 8's layout.
    rng = np.random.default_rng(3)
    used = fit.s_tdbm.features
    raw = pd.DataFrame(
        {k: fit.scaling[k].p95 + 3 * rng.random(5) * fit.scaling[k].span for k in fit.used_features}
    )
    scaled = np.column_stack([(raw[k] - fit.scaling[k].p5) / fit.scaling[k].span for k in used])
    want = scaled @ fit.s_tdbm.slopes[0] + fit.s_tdbm.intercepts[0]
    np.testing.assert_allclose(predict(fit, raw, duration_s=np.full(5, 1.0)).s_tdbm, want)


def test_paper_2018_stays_literal():
    fit = paper_2018()
    assert {s.transform for s in fit.scaling.values()} == {"linear"}
    assert fit.scaled_clip is None and fit.rate_min_window_s is None


def test_ridge_leave_one_clip_out_equals_refitting_without_the_clip():
    from sklearn.linear_model import Ridge

    rng = np.random.default_rng(1)
    x_clip = rng.normal(size=(12, 3))
    code = np.repeat(np.arange(12), rng.integers(2, 6, size=12))
    y = (x_clip[code] @ np.array([1.0, -0.5, 0.0]))[:, None] + rng.normal(size=(len(code), 2))
    got = fit_penalised("ridge", x_clip, y, code, inner_splits=3)
    alpha = got.penalty["alpha"]
    counts = np.bincount(code)
    means = np.array([y[code == c].mean(axis=0) for c in range(12)])
    for c in range(12):
        keep = np.arange(12) != c
        model = Ridge(alpha=alpha).fit(x_clip[keep], means[keep], sample_weight=counts[keep])
        np.testing.assert_allclose(
            got.loco[code == c], y[code == c] - model.predict(x_clip[c : c + 1]), atol=1e-8
        )
    full = Ridge(alpha=alpha).fit(x_clip, means, sample_weight=counts)
    np.testing.assert_allclose(got.coef[:, :-1], full.coef_, atol=1e-8)
    np.testing.assert_allclose(got.coef[:, -1], full.intercept_, atol=1e-8)


@pytest.mark.parametrize("method", ["lasso_ols", "ridge", "elastic_net"])
def test_each_method_fits_and_is_recorded(method):
    responses, feats = synthetic_survey()
    params = FitParams(
        feature_set="extended", behavior_features=("ttc_min", "v_nei"), method=method, n_boot=10
    )
    fit = fit_tdbm(responses, feats, params)
    payload = json.loads(json.dumps(fit.to_dict()))
    jsonschema.validate(payload, SCHEMA)
    assert payload["params"]["method"] == method
    # Risk grows with 1/TTC and with v_nei: every method finds both slopes positive.
    slopes = dict(zip(fit.behavior.features, fit.behavior.slopes[0], strict=True))
    assert slopes["ttc_min"] > 0 and slopes["v_nei"] > 0
    assert (payload["bootstrap"] is None) == (method != "lasso_ols")
    assert payload["loco_mae"]["aggressive"] < 1.2
    if method != "lasso_ols":
        assert "penalty" in payload["notes"]
    with pytest.raises(MappingError, match="method must be one of"):
        FitParams(method="lasso")


def hard_brake_fit(*, shrink: bool, clip: bool) -> Fit:
    """S_TDBM = the scaled hard_brake_rate (p5 = 0, p95 = 4 /min, median 0)."""
    scaling = {k: FeatureScaling(p5=0.0, p95=1.0, fill=0.5, fill_rule="median") for k in EXTENDED}
    scaling["hard_brake_rate"] = FeatureScaling(p5=0.0, p95=4.0, fill=0.0, fill_rule="median")
    one = ("hard_brake_rate",)
    return Fit(
        model="fit",
        feature_set="extended",
        scaling=scaling,
        behavior=LinearMap(one, BEHAVIOR_KEYS, np.tile([1.0, 0.0], (6, 1))),
        attention=LinearMap(one, ATTENTION_KEYS, np.tile([1.0, 0.0], (4, 1))),
        s_tdbm=LinearMap(one, ("s_tdbm",), np.array([[1.0, 0.0]])),
        scaled_clip=SCALED_CLIP if clip else None,
        rate_min_window_s=15.0 if shrink else None,
    )


def test_one_hard_brake_in_a_two_second_history_is_shrunk_and_clipped():
    # 2 s at 10 Hz, 25 m/s, braking at 6 m/s² from 0.5 s to 1.5 s: one onset in 2 s = 30 /min.
    t = np.arange(20) / 10.0
    tb = np.clip(t - 0.5, 0.0, 1.0)
    x = 25.0 * t - 3.0 * tb**2 - 6.0 * np.maximum(t - 1.5, 0.0) * 1.0
    v = 25.0 - 6.0 * tb
    hist = np.c_[t, x, np.full_like(t, 5.55), v]

    def score(fit: Fit) -> float:
        (s,) = scores_from_histories(fit, [hist], lane_width=3.7, lanes=3)
        return s.s_tdbm

    assert score(hard_brake_fit(shrink=False, clip=False)) == pytest.approx(30.0 / 4.0)
    assert score(hard_brake_fit(shrink=False, clip=True)) == pytest.approx(SCALED_CLIP[1])
    # Shrunk: w = 2/15 of 30 /min plus 13/15 of the median 0: 4 /min, scaled 1.0.
    assert score(hard_brake_fit(shrink=True, clip=True)) == pytest.approx(1.0)
    # A 15-s window keeps its rate.
    kept = shrink_rates(
        np.array([[6.0]]),
        ["hard_brake_rate"],
        np.array([15.0]),
        {"hard_brake_rate": FeatureScaling(0.0, 4.0, 0.0, "median")},
    )
    assert kept[0, 0] == 6.0


def test_tdbm_score_shrinks_the_rates_of_short_windows():
    from app.services.fitting import score_table

    fit = hard_brake_fit(shrink=True, clip=True)
    rows = pd.DataFrame(
        {k: [0.5, 0.5] for k in EXTENDED}
        | {"hard_brake_rate": [30.0, 3.0], "t_start": [0.0, 0.0], "t_end": [2.0, 20.0]}
    )
    got = score_table(rows, fit)["s_tdbm"].to_numpy()
    np.testing.assert_allclose(got, [1.0, 0.75])  # 2 s: shrunk to 4 /min; 20 s: kept
