"""The extended feature set on analytic tracks whose values follow in closed form."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from trackfactory import LANE_WIDTH, lane_centre, make_tracks, vehicle

from analysis.features import TTC_CAP_S, FeatureParams, compute_features, frame_quantities
from analysis.keys import EXTENDED_KEYS, FEATURE_KEYS, FEATURE_SETS, feature_keys
from analysis.kinematics import savgol_gain, savgol_window

FPS = 10.0
DT = 1.0 / FPS
LENGTH = 4.5  # [m] every car of trackfactory
PARAMS = FeatureParams(lane_centres_m=tuple((k, lane_centre(k)) for k in range(1, 6)))


def frames(seconds: float) -> np.ndarray:
    return np.arange(int(round(seconds * FPS)))


def extended(tracks, **kwargs) -> pd.DataFrame:
    table = compute_features(tracks, params=PARAMS, feature_set="extended", **kwargs)
    return table.set_index("vehicle_id")


def following(gap_m: float, v_follower: float, v_leader: float, seconds: float = 10.0):
    """A follower in lane 2 and its leader ahead, at constant speeds; ``gap_m`` at t = 0."""
    f = frames(seconds)
    t = f * DT
    y = np.full(f.size, lane_centre(2))
    return make_tracks(
        vehicle(1, f, x=10.0 + v_follower * t, y=y),
        vehicle(2, f, x=10.0 + gap_m + LENGTH + v_leader * t, y=y),
    )


def test_feature_sets_name_the_paper_keys_first():
    assert FEATURE_SETS["paper"] == FEATURE_KEYS
    assert FEATURE_SETS["extended"][: len(FEATURE_KEYS)] == FEATURE_KEYS
    assert FEATURE_SETS["extended"][len(FEATURE_KEYS) :] == EXTENDED_KEYS
    with pytest.raises(ValueError, match="feature_set"):
        feature_keys("everything")


def test_extended_columns_follow_the_paper_ten_and_paper_values_are_unchanged():
    tr = following(gap_m=20.0, v_follower=20.0, v_leader=20.0)
    paper = compute_features(tr, params=PARAMS)
    ext = compute_features(tr, params=PARAMS, feature_set="extended")
    keys = feature_keys("extended")
    assert list(ext.columns[7 : 7 + len(keys)]) == list(keys)
    assert not set(EXTENDED_KEYS) & set(paper.columns)
    pd.testing.assert_frame_equal(ext[list(paper.columns)], paper)


def test_constant_one_second_headway():
    # 20 m/s, 20 m from the front bumper to the leader's rear bumper: THW = 1.0 s throughout.
    row = extended(following(gap_m=20.0, v_follower=20.0, v_leader=20.0)).loc[1]
    assert row["thw_mean"] == pytest.approx(1.0, abs=1e-9)
    assert row["thw_min"] == pytest.approx(1.0, abs=1e-9)
    assert row["s_front_min"] == pytest.approx(20.0, abs=1e-9)
    # Not closing: TTC is the cap, and there is no exposure.
    assert row["ttc_min"] == TTC_CAP_S
    assert row["tet3"] == 0.0


@pytest.mark.parametrize(("gap_m", "share"), [(16.0, 1.0), (24.0, 0.0)])
def test_thw_lt1_is_the_share_of_the_window_under_one_second(gap_m, share):
    rows = extended(following(gap_m=gap_m, v_follower=20.0, v_leader=20.0))
    assert rows.loc[1, "thw_lt1"] == share
    assert rows.loc[1, "thw_mean"] == pytest.approx(gap_m / 20.0, abs=1e-9)
    # The leader has no leader: headway undefined (NaN), exposure zero.
    assert np.isnan(
        rows.loc[2, ["thw_mean", "thw_min", "ttc_min", "s_front_min"]].astype(float)
    ).all()
    assert rows.loc[2, "thw_lt1"] == 0.0 and rows.loc[2, "tet3"] == 0.0


def test_constant_closing_speed_gives_known_ttc_and_tet():
    # Closing at 5 m/s from 60.25 m: gap(t) = 60.25 - 5t, TTC(t) = 12.05 - t over t = 0..9.9 s.
    # TTC < 3 s for t > 9.05 s: the 9 samples t = 9.1..9.9 s, 0.9 s of the 10 s window.
    row = extended(following(gap_m=60.25, v_follower=25.0, v_leader=20.0)).loc[1]
    assert row["ttc_min"] == pytest.approx(12.05 - 9.9, abs=1e-9)
    assert row["tet3"] == pytest.approx(0.09, abs=1e-12)
    assert row["s_front_min"] == pytest.approx(60.25 - 5 * 9.9, abs=1e-9)
    assert row["thw_min"] == pytest.approx((60.25 - 5 * 9.9) / 25.0, abs=1e-9)
    t = frames(10.0) * DT
    assert row["thw_mean"] == pytest.approx(np.mean((60.25 - 5 * t) / 25.0), abs=1e-9)


def test_overlap_in_the_same_lane_counts_as_zero_gap():
    # The "leader" alongside (its front bumper 2 m ahead, overlapping us, and 0.5 m/s slower: it
    # stays ahead for the 3 s): headway 0, and TTC 0 since we are closing.
    row = extended(following(gap_m=-2.5, v_follower=20.5, v_leader=20.0, seconds=3.0)).loc[1]
    assert row["thw_min"] == 0.0 and row["ttc_min"] == 0.0
    assert row["thw_lt1"] == 1.0 and row["tet3"] == 1.0


def test_acc_long_std_matches_the_filtered_sinusoid():
    # x = v t + B sin(ωt): a_x = -Bω² sin(ωt); over whole periods its std is G·Bω²/√2.
    b, period = 1.5, 5.0
    omega = 2 * np.pi / period
    f = frames(60)
    t = f * DT
    tr = make_tracks(vehicle(1, f, x=25.0 * t + b * np.sin(omega * t), y=np.full(f.size, 5.55)))
    window = pd.DataFrame(
        {"vehicle_id": [1], "start_frame": [100], "end_frame": [100 + 5 * 50 - 1]}
    )
    row = extended(tr, windows=window).loc[1]
    gain = savgol_gain(omega, window=savgol_window(1.5, FPS), fps=FPS, deriv=2)
    assert row["acc_long_std"] == pytest.approx(gain * b * omega**2 / np.sqrt(2), rel=1e-9)
    assert row["acc_lat_rms"] == pytest.approx(0.0, abs=1e-9)


def test_acc_lat_rms_matches_the_filtered_weave():
    amp, period = 0.4, 4.0
    omega = 2 * np.pi / period
    f = frames(60)
    t = f * DT
    y = lane_centre(2) + amp * np.sin(omega * t)
    tr = make_tracks(vehicle(1, f, x=20.0 * t, y=y, lane=2))
    window = pd.DataFrame(
        {"vehicle_id": [1], "start_frame": [100], "end_frame": [100 + 10 * 40 - 1]}
    )
    row = extended(tr, windows=window).loc[1]
    gain = savgol_gain(omega, window=savgol_window(1.5, FPS), fps=FPS, deriv=2)
    assert row["acc_lat_rms"] == pytest.approx(gain * amp * omega**2 / np.sqrt(2), rel=1e-9)
    assert row["acc_long_std"] == pytest.approx(0.0, abs=1e-9)


def test_hard_brake_rate_counts_each_braking_run_once():
    # 60 s at 30 m/s with two 3-s brakings at 4 m/s² (t = 10..13 s and 30..33 s): 2 per minute.
    f = frames(60)
    t = f * DT
    accel = np.where(((t >= 10) & (t < 13)) | ((t >= 30) & (t < 33)), -4.0, 0.0)
    v = 30.0 + np.concatenate(([0.0], np.cumsum(accel[:-1]) * DT))
    x = np.concatenate(([0.0], np.cumsum((v[:-1] + v[1:]) / 2) * DT))
    row = extended(make_tracks(vehicle(1, f, x=x, y=np.full(f.size, 5.55)))).loc[1]
    assert row["hard_brake_rate"] == pytest.approx(2.0, abs=1e-12)
    q = frame_quantities(make_tracks(vehicle(1, f, x=x, y=np.full(f.size, 5.55))), PARAMS,
                         feature_set="extended")  # fmt: skip
    assert q.brake_onset.sum() == 2


def test_rates_are_counts_and_integrals_per_unit_time():
    # A clean lane change (lane 2 -> 3) in 40 s, with a car alongside to make v_nei non-zero.
    f = frames(40)
    t = f * DT
    s = np.clip((t - 20.0) / 4.0 + 0.5, 0.0, 1.0)
    y = lane_centre(2) + LANE_WIDTH * (1 - np.cos(np.pi * s)) / 2
    tr = make_tracks(
        vehicle(1, f, x=25.0 * t, y=y),
        vehicle(2, f, x=40.0 + 20.0 * t, y=np.full(f.size, lane_centre(1)) + 0.3),
    )
    rows = extended(tr)
    one = rows.loc[1]
    assert one["lane_changes"] == 1
    assert one["lane_change_rate"] == pytest.approx(1 / (40.0 / 60.0), rel=1e-12)
    assert one["v_nei"] > 0
    assert one["v_nei_rate"] == pytest.approx(one["v_nei"] / 40.0, rel=1e-12)
    two = rows.loc[2]
    assert two["s_center_rate"] == pytest.approx(two["s_center"] / 40.0, rel=1e-12)
    assert two["s_center_rate"] == pytest.approx(0.1 * 0.3, rel=1e-9)  # μ·|offset|


def test_d_nei_min_is_the_gap_between_outlines():
    # Car 2 in the lane to the right, its centre 10 m ahead: outlines 10 - 4.5 = 5.5 m apart
    # along the road and 3.7 - 1.8 = 1.9 m across it.
    f = frames(5)
    t = f * DT
    tr = make_tracks(
        vehicle(1, f, x=20.0 * t, y=np.full(f.size, lane_centre(2))),
        vehicle(2, f, x=10.0 + 20.0 * t, y=np.full(f.size, lane_centre(3))),
        vehicle(3, f + 100, x=20.0 * t, y=np.full(f.size, lane_centre(3))),  # alone, later
    )
    rows = extended(tr)
    assert rows.loc[1, "d_nei_min"] == pytest.approx(np.hypot(5.5, 1.9), abs=1e-9)
    assert rows.loc[2, "d_nei_min"] == pytest.approx(np.hypot(5.5, 1.9), abs=1e-9)
    assert np.isnan(rows.loc[3, "d_nei_min"])


def test_tumbling_windows_of_the_extended_set():
    tr = following(gap_m=60.25, v_follower=25.0, v_leader=20.0, seconds=10.0)
    rows = compute_features(tr, params=PARAMS, feature_set="extended", window_s=5.0)
    first, second = rows[rows["vehicle_id"] == 1].itertuples()
    # TTC = 12.05 - t: at least 7.15 s in the first window, 2.15 s in the second.
    assert first.ttc_min == pytest.approx(12.05 - 4.9, abs=1e-9) and first.tet3 == 0.0
    assert second.ttc_min == pytest.approx(2.15, abs=1e-9)
    assert second.tet3 == pytest.approx(0.9 / 5.0, abs=1e-12)
