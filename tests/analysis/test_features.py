"""The ten features on analytic tracks whose values a reader can work out by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from trackfactory import LANE_WIDTH, lane_centre, make_tracks, vehicle

from analysis.features import (
    FeatureParams,
    MissingLateralWarning,
    compute_features,
    lane_change_rows,
)
from analysis.keys import FEATURE_KEYS
from analysis.kinematics import savgol_gain, savgol_window

FPS = 10.0
DT = 1.0 / FPS
CENTRES = tuple((lane, lane_centre(lane)) for lane in range(1, 6))
PARAMS = FeatureParams(lane_centres_m=CENTRES)


def frames(seconds: float) -> np.ndarray:
    return np.arange(int(round(seconds * FPS)))


def only(table: pd.DataFrame, vehicle_id: int) -> pd.Series:
    return table.set_index("vehicle_id").loc[vehicle_id]


def test_features_constant_speed_have_zero_jerk():
    f = frames(30)
    t = f * DT
    tr = make_tracks(vehicle(1, f, x=5.0 + 25.0 * t, y=np.full(f.size, lane_centre(2))))
    row = only(compute_features(tr, params=PARAMS), 1)
    assert row["j_p"] == pytest.approx(0.0, abs=1e-9)
    assert row["j_l"] == pytest.approx(0.0, abs=1e-9)
    assert row["v_avg"] == pytest.approx(25.0, abs=1e-9)
    assert row["s_center"] == pytest.approx(0.0, abs=1e-12)
    assert row["lane_changes"] == 0
    # Alone on the road: no leader, follower or adjacent cars, and nothing to be faster than.
    assert np.isnan(row[["v_front", "v_back", "v_left", "v_right", "s_front"]].astype(float)).all()
    assert row["v_nei"] == 0.0
    assert row[["n_front", "n_back", "n_left", "n_right", "n_nei"]].sum() == 0
    assert row["n_frames"] == 300
    assert row["t_end"] - row["t_start"] == pytest.approx(30.0)


def _interior(tr, vehicle_id: int, first: int, last: int) -> pd.DataFrame:
    """A window away from the track ends, where the filter's edge fit plays no part."""
    return pd.DataFrame({"vehicle_id": [vehicle_id], "start_frame": [first], "end_frame": [last]})


def test_features_lateral_weave_jerk_matches_closed_form():
    # y = c + A sin(ωt): lateral jerk -Aω³cos(ωt); the filter scales it by its gain G(ω).
    amp, period = 0.4, 4.0
    omega = 2 * np.pi / period
    f = frames(60)
    t = f * DT
    tr = make_tracks(vehicle(1, f, x=20.0 * t, y=lane_centre(2) + amp * np.sin(omega * t), lane=2))
    first, last = 100, 100 + 10 * 40 - 1  # ten whole periods of 40 frames
    row = only(compute_features(tr, params=PARAMS, windows=_interior(tr, 1, first, last)), 1)
    gain = savgol_gain(omega, window=savgol_window(1.5, FPS), fps=FPS, deriv=3)
    tw = np.arange(first, last + 1) * DT
    exact = gain * amp * omega**3 * np.mean(np.abs(np.cos(omega * tw)))
    assert row["j_l"] == pytest.approx(exact, rel=1e-9)
    # The textbook value A·ω³·2/π, up to the filter's stated attenuation G.
    assert row["j_l"] == pytest.approx(gain * amp * omega**3 * 2 / np.pi, rel=5e-3)
    assert 0.9 < gain < 1.0
    assert row["j_p"] == pytest.approx(0.0, abs=1e-9)


def test_features_sinusoidal_speed_jerk_matches_closed_form():
    # x = v t + B sin(ωt): jerk along the lane -Bω³cos(ωt).
    b, period = 1.5, 5.0
    omega = 2 * np.pi / period
    f = frames(60)
    t = f * DT
    tr = make_tracks(
        vehicle(1, f, x=22.0 * t + b * np.sin(omega * t), y=np.full(f.size, lane_centre(3)))
    )
    first, last = 100, 100 + 8 * 50 - 1  # eight whole periods of 50 frames
    row = only(compute_features(tr, params=PARAMS, windows=_interior(tr, 1, first, last)), 1)
    gain = savgol_gain(omega, window=savgol_window(1.5, FPS), fps=FPS, deriv=3)
    tw = np.arange(first, last + 1) * DT
    exact = gain * b * omega**3 * np.mean(np.abs(np.cos(omega * tw)))
    assert row["j_p"] == pytest.approx(exact, rel=1e-9)
    assert row["j_p"] == pytest.approx(gain * b * omega**3 * 2 / np.pi, rel=5e-3)
    assert row["j_l"] == pytest.approx(0.0, abs=1e-9)
    # v_avg: the mean of v + Bω cos(ωt) over whole periods is v (up to the filter's gain).
    assert row["v_avg"] == pytest.approx(22.0, rel=1e-3)


@pytest.mark.parametrize("offset", [0.6, -0.9])
def test_features_constant_offset_scores_mu_offset_duration(offset):
    f = frames(20)
    t = f * DT
    tr = make_tracks(vehicle(1, f, x=25.0 * t, y=np.full(f.size, lane_centre(2) + offset)))
    params = FeatureParams(lane_centres_m=CENTRES, mu_m=0.1)
    row = only(compute_features(tr, params=params), 1)
    duration = row["t_end"] - row["t_start"]
    assert duration == pytest.approx(20.0)
    assert row["s_center"] == pytest.approx(0.1 * abs(offset) * duration, rel=1e-9)


def test_features_lane_centre_estimated_as_median_of_lane():
    # Three centred cars define lane 2's centre; the fourth drives 0.5 m off it.
    f = frames(20)
    t = f * DT
    cars = [
        vehicle(i, f, x=30.0 * i + 25.0 * t, y=np.full(f.size, lane_centre(2))) for i in (1, 2, 3)
    ]
    cars.append(vehicle(4, f, x=200.0 + 25.0 * t, y=np.full(f.size, lane_centre(2) + 0.5)))
    table = compute_features(make_tracks(*cars))
    assert only(table, 4)["s_center"] == pytest.approx(0.1 * 0.5 * 20.0, rel=1e-9)
    assert only(table, 1)["s_center"] == pytest.approx(0.0, abs=1e-12)


def _lane_change_y(t: np.ndarray, t_cross: float, duration: float) -> np.ndarray:
    """Smooth move from lane 2's centre to lane 3's, centred on ``t_cross``."""
    s = np.clip((t - t_cross) / duration + 0.5, 0.0, 1.0)
    return lane_centre(2) + LANE_WIDTH * (1 - np.cos(np.pi * s)) / 2


def test_features_clean_lane_change_scores_about_zero():
    f = frames(30)
    t = f * DT
    y = _lane_change_y(t, t_cross=15.0, duration=3.0)
    tr = make_tracks(vehicle(1, f, x=25.0 * t, y=y))
    row = only(compute_features(tr, params=PARAMS), 1)
    assert row["lane_changes"] == 1
    assert row["s_center"] == pytest.approx(0.0, abs=1e-9)
    # The same lateral motion drifting back and forth inside one lane scores far more.
    weave = lane_centre(2) + 0.8 * np.sin(2 * np.pi * t / 4.0)
    weaving = only(
        compute_features(make_tracks(vehicle(2, f, x=25.0 * t, y=weave, lane=2)), params=PARAMS), 2
    )
    off_centre = 0.1 * 0.8 * 30.0  # μ·|offset|·T of a car parked 0.8 m off centre
    assert weaving["s_center"] > 5 * off_centre
    assert weaving["lane_changes"] == 0


def test_features_lane_id_flicker_is_no_change():
    # The car grazes the lane 2/3 boundary for 0.5 s (< k = 2 s) and comes back.
    f = frames(30)
    t = f * DT
    y = lane_centre(2) + 1.95 * np.exp(-(((t - 15.0) / 0.6) ** 2))
    lane = np.where(y >= 2 * LANE_WIDTH, 3, 2)
    assert 0 < (lane == 3).sum() < 2.0 * FPS
    tr = make_tracks(vehicle(1, f, x=25.0 * t, y=y, lane=lane))
    row = only(compute_features(tr, params=PARAMS), 1)
    assert row["lane_changes"] == 0


def test_lane_change_rows_k_second_rule():
    vid = np.zeros(60, dtype=np.int64)
    frame = np.arange(60)
    # 2 for 2 s, 3 for 0.5 s (flicker), 2 for 1 s (between flickers), 3 for 2.5 s (stable).
    lane = np.array([2] * 20 + [3] * 5 + [2] * 10 + [3] * 25)
    rows = lane_change_rows(vid, frame, lane, min_frames=20)
    assert np.flatnonzero(rows).tolist() == [35]


@pytest.mark.parametrize("length_b", [4.5, 16.0])
def test_features_passing_cars_v_nei_matches_asinh(length_b):
    # A (lane 1, 30 m/s, 4.5 m) overtakes B (lane 2, 24 m/s) whose front bumper is 40 m ahead.
    f = frames(20)
    t = f * DT
    va, vb, x0 = 30.0, 24.0, 40.0
    h = LANE_WIDTH
    tr = make_tracks(
        vehicle(1, f, x=va * t, y=np.full(f.size, lane_centre(1))),
        vehicle(2, f, x=x0 + vb * t, y=np.full(f.size, lane_centre(2)), length=length_b),
    )
    table = compute_features(tr, params=PARAMS)
    a, b = only(table, 1), only(table, 2)
    dv = va - vb
    # Distances are centre to centre: B's centre starts c0 ahead of A's.
    c0 = (x0 - length_b / 2) - (0.0 - 4.5 / 2)
    # ∫ dv / sqrt((c0 - dv·t)² + h²) dt = asinh((dv·t - c0) / h); the frames sum is the midpoint
    # rule, i.e. the integral over [t0 - dt/2, t_last + dt/2].
    t0, t1 = -DT / 2, t[-1] + DT / 2
    closed = np.arcsinh((dv * t1 - c0) / h) - np.arcsinh((dv * t0 - c0) / h)
    assert a["v_nei"] == pytest.approx(closed, rel=1e-3)
    assert b["v_nei"] == 0.0  # never faster than A
    # Adjacent-lane relative speed, over the frames where the other car is within ±50 m.
    within = np.abs(x0 + vb * t - va * t) <= 50.0
    assert a["n_right"] == within.sum()
    assert a["v_right"] == pytest.approx(dv, abs=1e-9)
    assert b["n_left"] == within.sum()
    assert b["v_left"] == pytest.approx(-dv, abs=1e-9)
    assert np.isnan(a["v_left"]) and np.isnan(b["v_right"])


def test_features_follower_closing_on_leader():
    f = frames(10)
    t = f * DT
    v_lead, v_follow, gap0, length = 20.0, 23.0, 45.0, 4.5
    tr = make_tracks(
        vehicle(
            1, f, x=gap0 + length + v_lead * t, y=np.full(f.size, lane_centre(2)), length=length
        ),
        vehicle(2, f, x=v_follow * t, y=np.full(f.size, lane_centre(2)), length=length),
    )
    table = compute_features(tr, params=PARAMS)
    follower, leader = only(table, 2), only(table, 1)
    assert follower["v_front"] == pytest.approx(v_follow - v_lead, abs=1e-9)
    assert leader["v_back"] == pytest.approx(v_lead - v_follow, abs=1e-9)
    gap = gap0 + (v_lead - v_follow) * t  # bumper to bumper
    assert follower["s_front"] == pytest.approx(gap.mean(), abs=1e-9)
    assert follower["n_front"] == leader["n_back"] == f.size
    assert np.isnan(leader["v_front"]) and np.isnan(follower["v_back"])


def test_features_tumbling_windows_are_complete_and_aligned():
    f = frames(35)
    t = f * DT
    tr = make_tracks(vehicle(7, f, x=25.0 * t, y=np.full(f.size, lane_centre(2))))
    table = compute_features(tr, params=PARAMS, window_s=10.0)
    assert table["start_frame"].tolist() == [0, 100, 200]
    assert table["end_frame"].tolist() == [99, 199, 299]
    assert (table["n_frames"] == 100).all()
    assert table["t_start"].tolist() == [0.0, 10.0, 20.0]
    assert table["t_end"].tolist() == [10.0, 20.0, 30.0]


def test_features_without_lateral_position_are_nan_with_warning():
    f = frames(10)
    t = f * DT
    tr = make_tracks(
        vehicle(1, f, x=25.0 * t, y=np.zeros(f.size), lane=2),
        vehicle(2, f, x=30.0 + 20.0 * t, y=np.zeros(f.size), lane=1),
    )
    assert not tr.has_lateral
    with pytest.warns(MissingLateralWarning, match="lateral"):
        table = compute_features(tr)
    assert table["j_l"].isna().all() and table["s_center"].isna().all()
    # Longitudinal features are unaffected; distances use nominal lane centres (3.7 m apart).
    assert table["j_p"].notna().all() and (table["v_nei"] > 0).any()


def test_features_columns_follow_design_keys():
    f = frames(5)
    tr = make_tracks(vehicle(1, f, x=25.0 * f * DT, y=np.full(f.size, lane_centre(2))))
    table = compute_features(tr, params=PARAMS)
    assert list(table.columns[7:17]) == list(FEATURE_KEYS)
    for name in ("lane_changes", "n_front", "n_back", "n_left", "n_right", "n_nei"):
        assert name in table.columns


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("k_s", 0.0),
        ("tau_s", -1.0),
        ("mu_m", -0.1),
        ("d_min_m", float("nan")),
        ("smooth_window_s", 0.0),
    ],
)
def test_feature_params_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=f"`{field}` must be"):
        FeatureParams(**{field: value})


def test_features_bad_window_names_vehicle():
    f = frames(5)
    tr = make_tracks(vehicle(1, f, x=25.0 * f * DT, y=np.full(f.size, lane_centre(2))))
    windows = pd.DataFrame({"vehicle_id": [9], "start_frame": [0], "end_frame": [4]})
    with pytest.raises(ValueError, match="vehicle 9 is not in"):
        compute_features(tr, windows=windows)


@pytest.mark.parametrize("n_frames", [2, 4, 6])
def test_features_of_a_site_shorter_than_the_filter_window(n_frames):
    # Four samples at 2 Hz (a planner history): the 1.5 s window needs 5, the site has fewer.
    fps = 2.0
    f = np.arange(n_frames)
    tr = make_tracks(
        vehicle(
            1,
            f,
            x=26.0 * f / fps,
            y=np.full(n_frames, lane_centre(2)),
            speed=np.full(n_frames, 26.0),
            fps=fps,
        ),
        fps=fps,
    )
    row = only(compute_features(tr, params=PARAMS), 1)
    assert row["n_frames"] == n_frames
    if n_frames < 5:  # too short for a cubic fit: no jerks, speed as recorded
        assert np.isnan(row["j_p"]) and row["v_avg"] == pytest.approx(26.0)
    else:
        assert row["j_p"] == pytest.approx(0.0, abs=1e-9)
        assert row["v_avg"] == pytest.approx(26.0)
