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
    scores_from_history,
)

T = np.arange(0.0, 15.0, 0.1)


def steady(x0: float, y: float, v: float) -> np.ndarray:
    return np.c_[T, x0 + v * T, np.full_like(T, y), np.full_like(T, v)]


def weaving(x0: float, y: float, v: float) -> np.ndarray:
    return np.c_[T, x0 + v * T, y + 1.2 * np.sin(2 * np.pi * T / 4.0), np.full_like(T, v)]


def test_history_scores_equal_features_then_mapping() -> None:
    fit = paper_2018()
    hist = [steady(0.0, 5.55, 25.0), weaving(30.0, 5.55, 25.0), steady(-40.0, 1.85, 32.0)]
    got = scores_from_history(fit, hist, lane_width=3.7, lanes=3)
    tracks = histories_to_tracks(hist, lane_width=3.7, lanes=3)
    feats = compute_features(tracks).sort_values("vehicle_id")
    want = predict(fit, feats.loc[:, list(FEATURE_KEYS)].reset_index(drop=True))
    np.testing.assert_allclose([s.s_tdbm for s in got], want.s_tdbm)
    np.testing.assert_allclose(
        [s.attention for s in got], want.attention.loc[:, list(ATTENTION_KEYS)].to_numpy()
    )
    assert all(s.source == "history" for s in got)


def test_weaving_history_scores_less_safe_than_steady_driving() -> None:
    straight, weave = scores_from_history(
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
