"""Neighbour scores from features and from a recent history (trajectory core + mapping)."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.features import compute_features
from analysis.keys import ATTENTION_KEYS, FEATURE_KEYS
from analysis.mapping import paper_2018, predict
from analysis.navigation.scores import (
    NeighborScores,
    ScoreError,
    histories_to_tracks,
    scores_from_features,
    scores_from_histories,
)

T = np.arange(0.0, 15.0, 0.1)


def steady(x0: float, y: float, v: float) -> np.ndarray:
    return np.c_[T, x0 + v * T, np.full_like(T, y), np.full_like(T, v)]


def weaving(x0: float, y: float, v: float) -> np.ndarray:
    return np.c_[T, x0 + v * T, y + 1.2 * np.sin(2 * np.pi * T / 4.0), np.full_like(T, v)]


def test_history_scores_equal_features_then_mapping() -> None:
    fit = paper_2018()
    hist = [steady(0.0, 5.55, 25.0), weaving(30.0, 5.55, 25.0), steady(-40.0, 1.85, 32.0)]
    got = scores_from_histories(fit, hist, lane_width=3.7, lanes=3, reference_window_s=None)
    tracks = histories_to_tracks(hist, lane_width=3.7, lanes=3)
    feats = compute_features(tracks).sort_values("vehicle_id")
    want = predict(fit, feats.loc[:, list(FEATURE_KEYS)].reset_index(drop=True))
    np.testing.assert_allclose([s.s_tdbm for s in got], want.s_tdbm)
    np.testing.assert_allclose(
        [s.attention for s in got], want.attention.loc[:, list(ATTENTION_KEYS)].to_numpy()
    )
    assert all(s.source == "history" for s in got)


def test_weaving_history_scores_less_safe_than_steady_driving() -> None:
    straight, weave = scores_from_histories(
        paper_2018(), [steady(0.0, 5.55, 25.0), weaving(30.0, 9.25, 25.0)], lane_width=3.7, lanes=3
    )
    assert weave.s_tdbm < straight.s_tdbm - 3.0  # s_center has the paper's largest weight


def test_features_path_matches_predict_and_rejects_unknown_keys() -> None:
    feats = {"s_center": 2.0, "v_nei": 30.0, "s_front": 15.0, "v_avg": 27.0, "j_l": 0.4}
    (sc,) = scores_from_features(paper_2018(), [feats])
    want = predict(paper_2018(), feats)
    assert sc.s_tdbm == pytest.approx(float(want.s_tdbm[0]))
    with pytest.raises(ScoreError, match="unknown key"):
        scores_from_features(paper_2018(), [{"speed": 3.0}])


def test_bad_history_and_scores_are_named() -> None:
    with pytest.raises(ScoreError, match="neighbour 0"):
        histories_to_tracks([np.zeros((3, 3))], lane_width=3.7, lanes=3)
    with pytest.raises(ScoreError, match="lack"):
        NeighborScores.from_mapping({"s_tdbm": 1.0})
    with pytest.raises(ScoreError, match="finite"):
        NeighborScores(s_tdbm=float("nan"), attention=(0.0, 0.0, 0.0, 0.0))


def test_integral_features_are_rescaled_to_the_reference_window() -> None:
    """A 5-s history is judged like a 15-s one: v_nei and s_center are scaled by 15 / 5."""
    fit = paper_2018()
    t = np.arange(0.0, 5.0, 0.1)
    short = [np.c_[t, 25 * t, np.full_like(t, 5.55 + 0.5), np.full_like(t, 25.0)],
             np.c_[t, 40 + 20 * t, np.full_like(t, 1.85), np.full_like(t, 20.0)]]  # fmt: skip
    feats = compute_features(histories_to_tracks(short, lane_width=3.7, lanes=3))
    feats = feats.sort_values("vehicle_id").reset_index(drop=True)
    for key in ("v_nei", "s_center"):
        feats[key] = feats[key] * 15.0 / 5.0
    want = predict(fit, feats.loc[:, list(FEATURE_KEYS)])
    got = scores_from_histories(fit, short, lane_width=3.7, lanes=3)  # default: 15 s
    np.testing.assert_allclose([s.s_tdbm for s in got], want.s_tdbm, rtol=1e-12)


def test_the_ego_history_makes_the_ego_a_leader() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    ego = np.c_[t, 50 + 25 * t, np.full_like(t, 5.55), np.full_like(t, 25.0)]
    follower = np.c_[t, 40 + 25 * t, np.full_like(t, 5.55), np.full_like(t, 25.0)]
    fit = paper_2018()
    (alone,) = scores_from_histories(fit, [follower], lane_width=3.7, lanes=3)
    (behind_ego,) = scores_from_histories(fit, [follower], ego=ego, lane_width=3.7, lanes=3)
    assert "s_front" in alone.imputed and "s_front" not in behind_ego.imputed
    # 10 m between front bumpers, the ego 4.8 m long: a 5.2 m gap, far below p95 ("far").
    tracks = histories_to_tracks([follower, ego], lane_width=3.7, lanes=3, lengths=[4.8, 4.8])
    row = compute_features(tracks).set_index("vehicle_id").loc[1]
    assert row["s_front"] == pytest.approx(5.2, abs=1e-9)
    assert behind_ego.s_tdbm < alone.s_tdbm  # the short gap lowers S (eq. 8: +2.24·s_front)


def test_extended_fit_scores_from_the_extended_features() -> None:
    """A fit on the extended set computes the extended features from the histories."""
    from analysis.mapping import Fit, LinearMap
    from analysis.mapping.scaling import percentile_scaling

    keys = ("thw_min", "v_avg")
    scaling = percentile_scaling(np.array([[0.5, 20.0], [3.0, 30.0]]), keys)
    zero = np.zeros((6, 3))
    fit = Fit(
        model="test",
        feature_set="extended",
        scaling=scaling,
        behavior=LinearMap(keys, tuple("abcdef"), zero),
        attention=LinearMap(keys, ATTENTION_KEYS, np.zeros((4, 3))),
        s_tdbm=LinearMap(keys, ("s_tdbm",), np.array([[4.0, 0.0, -1.0]])),  # S = 4·thw' - 1
    )
    t = np.arange(0.0, 10.0, 0.1)
    ego = np.c_[t, 50 + 20 * t, np.full_like(t, 5.55), np.full_like(t, 20.0)]
    follower = np.c_[t, 50 - 4.8 - 20.0 + 20 * t, np.full_like(t, 5.55), np.full_like(t, 20.0)]
    (sc,) = scores_from_histories(fit, [follower], ego=ego, lane_width=3.7, lanes=3)
    thw_scaled = (1.0 - scaling["thw_min"].p5) / scaling["thw_min"].span  # 20 m at 20 m/s
    assert sc.s_tdbm == pytest.approx(4.0 * thw_scaled - 1.0, abs=1e-9)
    assert sc.imputed == ()
