"""Identification by itself: the AUC of the risk weight against known labels, on analytic
traffic with a model whose safety score is a closed form of one feature."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from trackfactory import LANE_WIDTH, lane_centre, make_tracks, vehicle

from analysis.errors import InputError
from analysis.mapping import paper_2018
from analysis.mapping.record import LinearMap
from analysis.navigation.identification import (
    HISTORY_S,
    auc,
    auc_by_history,
    auc_intervals,
    clip_auc,
    resampled_aucs,
    risk_by_history,
)


def _speed_model():  # type: ignore[no-untyped-def]
    # S_TDBM = -(scaled v_avg): the faster, the less safe, the higher the risk weight
    return replace(paper_2018(), s_tdbm=LinearMap(("v_avg",), ("s_tdbm",), np.array([[-1.0, 0.0]])))


def _traffic(seconds: float = 20.0):  # type: ignore[no-untyped-def]
    frames = np.arange(int(seconds * 10) + 1)
    t = frames / 10.0
    cars = []
    # three fast cars (the high-risk ones, 34-36 m/s) and three slow ones (21-23 m/s), one per
    # lane and far apart, each at a constant speed
    for k, (lane, v, x0) in enumerate(
        [
            (1, 35.0, 0.0),
            (2, 34.0, 60.0),
            (3, 36.0, 120.0),
            (1, 22.0, 300.0),
            (2, 21.0, 360.0),
            (3, 23.0, 420.0),
        ],  # fmt: skip
        start=1,
    ):
        cars.append(vehicle(k, frames, x=x0 + v * t, y=np.full(t.shape, lane_centre(lane))))
    return make_tracks(*cars)


LABELS = {1: True, 2: True, 3: True, 4: False, 5: False, 6: False}


def test_a_model_that_reads_speed_separates_fast_from_slow_at_every_history_length() -> None:
    table = risk_by_history(_speed_model(), _traffic(), LABELS, lane_width=LANE_WIDTH, lanes=3)
    # windows end at h, h + 5, ... <= 20 s: 4, 4, 4, 3, 2 windows for h = 1, 2, 5, 10, 15 s,
    # each with all six cars
    counts = table.groupby("history_s").size()
    assert counts.to_dict() == {1.0: 24, 2.0: 24, 5.0: 24, 10.0: 18, 15.0: 12}
    got = auc_by_history(table)
    assert list(got) == [f"{h:g}" for h in HISTORY_S]
    assert all(v == pytest.approx(1.0) for v in got.values())
    # the same ranking against flipped labels is perfectly wrong
    flipped = {k: not v for k, v in LABELS.items()}
    table = risk_by_history(_speed_model(), _traffic(), flipped, lane_width=LANE_WIDTH, lanes=3)
    assert all(v == pytest.approx(0.0) for v in auc_by_history(table).values())


def test_a_car_seen_for_less_than_the_window_is_not_scored_for_it() -> None:
    frames = np.arange(0, 201)
    late = np.arange(150, 201)  # appears at 15 s
    cars = [
        vehicle(1, frames, x=35.0 * frames / 10, y=np.full(frames.shape, lane_centre(1))),
        vehicle(2, late, x=200 + 22.0 * late / 10, y=np.full(late.shape, lane_centre(2))),
    ]
    table = risk_by_history(
        _speed_model(), make_tracks(*cars), {1: True, 2: False}, lane_width=LANE_WIDTH, lanes=3,
        history_s=(2.0, 10.0),
    )  # fmt: skip
    # 2 s windows end at 2, 7, 12 and 17 s; car 2, recorded from 15 s, is seen over the whole
    # of the last one only, and over no 10 s window
    two = table[table["history_s"] == 2.0]
    assert set(two.loc[two["vehicle_id"] == 2, "t_s"]) == {17.0}
    assert set(two.loc[two["vehicle_id"] == 1, "t_s"]) == {2.0, 7.0, 12.0, 17.0}
    assert 2 not in set(table.loc[table["history_s"] == 10.0, "vehicle_id"])


def test_clip_auc_and_one_class_and_bad_arguments() -> None:
    features = pd.DataFrame({k: [0.0] * 4 for k in paper_2018().scaling})
    features["v_avg"] = [35.0, 33.0, 20.0, 22.0]
    assert clip_auc(_speed_model(), features, [True, True, False, False]) == pytest.approx(1.0)
    assert auc(np.array([True, True]), np.array([0.2, 0.4])) is None
    with pytest.raises(InputError, match="every_s"):
        risk_by_history(_speed_model(), _traffic(), LABELS, lane_width=3.7, lanes=3, every_s=0)


def test_intervals_resample_whole_episodes() -> None:
    # two episodes with a perfect ranking and one with an inverted one: the pooled AUC lies
    # between, and the interval spans what resampling episodes can give
    rows = []
    for seed, flip in ((1, False), (2, False), (3, True)):
        for v, (risky, rho) in enumerate([(True, 0.9), (True, 0.8), (False, 0.2), (False, 0.1)]):
            rows.append({"seed": seed, "vehicle_id": v, "history_s": 5.0,
                         "high_risk": risky, "rho": 1.0 - rho if flip else rho})  # fmt: skip
    table = pd.DataFrame(rows)
    got = auc_intervals(table, n_boot=400, seed=1)["5"]
    assert got["n_rows"] == 12 and got["n_clusters"] == 3
    assert 0.0 < got["auc"] < 1.0
    assert got["low"] <= got["auc"] <= got["high"]
    assert got["high"] == pytest.approx(1.0)  # a resample of the two good episodes only


def test_resampled_aucs_equal_the_auc_of_each_resample_built_row_by_row() -> None:
    rng = np.random.default_rng(4)
    n, k = 300, 12
    cluster = rng.integers(k, size=n)
    labels = rng.random(n) < 0.3
    rho = np.round(rng.random(n) + 0.3 * labels, 2)  # rounded: ties between classes
    picks = rng.integers(k, size=(20, k))
    counts = np.stack([np.bincount(p, minlength=k) for p in picks]).astype(float)
    got = resampled_aucs(labels, rho, cluster, counts)
    for b, p in enumerate(picks):
        rows = np.concatenate([np.flatnonzero(cluster == c) for c in p])
        assert got[b] == pytest.approx(auc(labels[rows], rho[rows]), abs=1e-12)
    # every cluster once is the sample itself
    assert resampled_aucs(labels, rho, cluster, np.ones((1, k)))[0] == pytest.approx(
        auc(labels, rho), abs=1e-12
    )
