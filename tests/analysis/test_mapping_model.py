"""The built-in paper-2018 model, predict, and the JSON round trip of the fit record."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pytest

import analysis.mapping as mapping
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from analysis.mapping import Fit, FitParams, MappingError, paper_2018, predict

SCHEMA = json.loads((Path(mapping.__file__).with_name("fit.schema.json")).read_text())


def test_paper_model_reproduces_the_papers_matrices_exactly():
    fit = paper_2018()
    assert fit.behavior.features == ("s_center", "v_nei", "s_front", "v_avg", "j_l")
    assert fit.behavior.targets == BEHAVIOR_KEYS
    # Eq. 6, typed from the paper row by row.
    assert fit.behavior.matrix.tolist() == [
        [1.63, 4.04, -0.46, -0.82, 0.88, -2.58],
        [1.58, 3.08, -0.45, 0.02, -0.10, -1.67],
        [1.35, 4.08, -0.58, -0.43, -0.28, -1.99],
        [-1.51, -3.17, 1.06, 0.51, -0.51, 1.39],
        [-2.47, -2.60, 1.43, 0.98, -0.82, 1.27],
        [-3.59, -2.19, 1.75, 1.73, -0.30, 0.61],
    ]
    # Eq. 7: rows B_back, B_front, B_adj, B_far = following, preceding, adjacent, far.
    assert fit.attention.features == ("s_center", "v_nei", "v_avg")
    assert fit.attention.targets == ATTENTION_KEYS
    assert fit.attention.matrix.tolist() == [
        [0.54, 1.60, 0.11, -0.8],
        [-0.73, 1.66, 0.63, -0.07],
        [-0.14, 1.73, 0.25, 0.15],
        [0.25, 1.47, 0.17, -1.43],
    ]
    # Eq. 8.
    assert fit.s_tdbm.features == fit.behavior.features
    assert fit.s_tdbm.matrix.tolist() == [[-4.78, -7.89, 2.24, 1.69, -0.83, 4.69]]
    # Table III and the PCA percentages of §IV-D.
    assert list(fit.loocv_mae.values()) == [0.75, 0.94, 0.78, 0.7, 0.6, 0.89, 0.2, 0.49, 0.38, 0.23]
    np.testing.assert_allclose(
        fit.explained_variance_ratio, [0.7342, 0.1197, 0.0778, 0.0296, 0.0230, 0.0158]
    )
    assert fit.notes["scaling_reference"]["status"] == "computed"


def test_paper_model_payload_validates_against_the_schema():
    payload = paper_2018().to_dict()
    jsonschema.validate(payload, SCHEMA)
    assert payload["lasso_log10_alpha"] is None  # the paper publishes Fig. 4 only as a picture
    assert payload["behavior"]["coefficients"]["timid"] == [-3.59, -2.19, 1.75, 1.73, -0.30, 0.61]


def _at(fit: Fit, where: str) -> dict[str, float]:
    return {k: getattr(fit.scaling[k], where) for k in fit.used_features}


def test_predict_at_p5_gives_the_intercepts_and_at_p95_slopes_plus_intercepts():
    fit = paper_2018()
    low = predict(fit, _at(fit, "p5"))
    np.testing.assert_allclose(low.behavior.to_numpy()[0], fit.behavior.intercepts)
    np.testing.assert_allclose(low.attention.to_numpy()[0], fit.attention.intercepts)
    np.testing.assert_allclose(low.s_tdbm, [4.69])
    high = predict(fit, pd.DataFrame([_at(fit, "p95")], index=["car7"]))
    assert high.behavior.index.tolist() == ["car7"]
    np.testing.assert_allclose(high.behavior.to_numpy()[0], fit.behavior.matrix.sum(axis=1))
    np.testing.assert_allclose(high.s_tdbm, [-4.78 - 7.89 + 2.24 + 1.69 - 0.83 + 4.69])


def test_predict_treats_a_missing_leader_as_far():
    fit = paper_2018()
    features = _at(fit, "p5")
    features["s_front"] = None  # no leader
    far = dict(features, s_front=fit.scaling["s_front"].p95)
    np.testing.assert_allclose(predict(fit, features).behavior, predict(fit, far).behavior)


def test_predict_names_a_missing_feature():
    with pytest.raises(MappingError, match=r"lack column\(s\) \['v_nei'\]"):
        predict(paper_2018(), {"s_center": 1.0, "s_front": 3.0, "v_avg": 20.0, "j_l": 0.1})


def test_fit_params_reject_unknown_features_and_missing_thresholds():
    with pytest.raises(MappingError, match="unknown feature"):
        FitParams(behavior_features=("s_center", "speed"))
    with pytest.raises(MappingError, match="behavior_threshold must be given"):
        FitParams(behavior_features=None)
    with pytest.raises(MappingError, match="unknown fit parameter"):
        FitParams.from_dict({"alpha": 1})


def test_paper_model_round_trips_through_json():
    payload = json.loads(json.dumps(paper_2018().to_dict()))
    assert Fit.from_dict(payload).to_dict() == payload


def test_committed_reference_scaling_is_what_the_sample_traffic_gives():
    from analysis.mapping.reference import DEFAULT_REFERENCE_TRACKS, reference_scaling_payload

    if not DEFAULT_REFERENCE_TRACKS.is_file():
        pytest.skip(f"{DEFAULT_REFERENCE_TRACKS} is absent")
    fresh = reference_scaling_payload(DEFAULT_REFERENCE_TRACKS, window_s=15.0)
    committed = json.loads(mapping.model.PAPER_SCALING_PATH.read_text())
    # If this fails, the sample traffic changed: run `python -m analysis.mapping.reference`.
    assert committed["reference"]["source_sha256"] == fresh["reference"]["source_sha256"]
    assert committed["reference"]["n_windows"] == fresh["reference"]["n_windows"]
    for key, want in fresh["scaling"].items():
        got = committed["scaling"][key]
        assert got["fill_rule"] == want["fill_rule"]
        for field in ("p5", "p95", "fill"):
            # 1e-9: a real change of the sample or of a definition moves these by far more,
            # while a harmless reordering of floating-point sums moves their last digits.
            assert got[field] == pytest.approx(want[field], rel=1e-9, abs=1e-12), (key, field)
    assert paper_2018().scaling["s_front"].p95 == committed["scaling"]["s_front"]["p95"]


def test_paper_model_ranks_the_sample_traffic_driver_types_by_safety():
    """The published S_TDBM, with the reference scaling, on SUMO drivers of known type."""
    from analysis.features import compute_features
    from analysis.mapping.reference import DEFAULT_REFERENCE_TRACKS
    from analysis.readers import read_tracks

    types_csv = DEFAULT_REFERENCE_TRACKS.with_name("sample_traffic.types.csv")
    if not types_csv.is_file():
        pytest.skip(f"{types_csv} is absent")
    windows = compute_features(read_tracks(DEFAULT_REFERENCE_TRACKS)[0], window_s=15.0)
    types = pd.read_csv(types_csv, usecols=["vehicle_id", "driver_type"])
    scored = windows.assign(s_tdbm=predict(paper_2018(), windows).s_tdbm).merge(
        types, on="vehicle_id"
    )
    mean = scored.groupby("driver_type")["s_tdbm"].mean()
    # High S_TDBM = safe: timid above careful above the weaving and the aggressive drivers.
    assert mean["timid"] > mean["careful"] > max(mean["weaving"], mean["aggressive"])
    assert mean["aggressive"] < 0 < mean["careful"]


def test_rebase_puts_the_paper_model_on_the_scale_of_given_clips():
    from analysis.mapping import rebase

    clips = pd.DataFrame({k: np.arange(101.0) for k in paper_2018().used_features})
    clips.loc[0, "s_front"] = np.nan
    fit = rebase(paper_2018(), clips, source="101 test clips")
    assert fit.scaling["v_nei"].p5 == 5.0 and fit.scaling["v_nei"].p95 == 95.0
    assert fit.scaling["s_front"].p5 == pytest.approx(5.95)  # the NaN clip has no gap
    assert fit.notes["scaling_reference"] == {
        "status": "rebased",
        "source": "101 test clips",
        "n_clips": 101,
    }
    assert fit.behavior.matrix.tolist() == paper_2018().behavior.matrix.tolist()
    # At p5 of the new scale the prediction is the intercepts again.
    at_p5 = {k: fit.scaling[k].p5 for k in fit.used_features}
    np.testing.assert_allclose(predict(fit, at_p5).s_tdbm, [4.69])
    with pytest.raises(MappingError, match="constant"):
        rebase(paper_2018(), clips.assign(v_avg=3.0), source="x")
