"""No silent data errors: gaps in a track, and vehicles without a recorded length."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from trackfactory import lane_centre, make_tracks, vehicle

from analysis.features import (
    FeatureParams,
    MissingLengthWarning,
    compute_features,
)
from analysis.kinematics import gap_plan, smoothed_kinematics

FPS = 10.0
DT = 1.0 / FPS
PARAMS = FeatureParams(lane_centres_m=tuple((k, lane_centre(k)) for k in range(1, 6)))


def steady(frames: np.ndarray, v: float = 25.0, *, y: float | None = None, vid: int = 1):
    t = frames * DT
    return vehicle(vid, frames, x=5.0 + v * t, y=np.full(frames.size, y or lane_centre(2)))


def features(*vehicles, **kwargs):
    return compute_features(make_tracks(*vehicles), params=PARAMS, **kwargs).set_index("vehicle_id")


def test_one_dropped_sample_leaves_a_steady_car_steady():
    # Before the gap rule this gave j_p = 2.3 m/s³ (the filter read the jump as motion).
    f = np.delete(np.arange(300), 150)
    row = features(steady(f)).loc[1]
    assert row["j_p"] == pytest.approx(0.0, abs=1e-9)
    assert row["v_avg"] == pytest.approx(25.0, abs=1e-9)
    assert row["n_frames"] == 299


def test_every_other_sample_dropped_keeps_speed_and_integrals():
    # Before the gap rule v_avg came out 33 m/s instead of 25 (and integrals halved).
    f = np.arange(0, 300, 2)
    offset = 0.5
    row = features(steady(f, y=lane_centre(2) + offset)).loc[1]
    assert row["v_avg"] == pytest.approx(25.0, abs=1e-9)
    assert row["j_p"] == pytest.approx(0.0, abs=1e-9)
    # s_center = μ·|offset|·T over the time the rows cover: frames 0..298, i.e. 29.9 s.
    assert row["t_end"] - row["t_start"] == pytest.approx(29.9)
    assert row["s_center"] == pytest.approx(0.1 * offset * 29.9, rel=1e-12)


def test_integrals_over_a_sparse_track_equal_the_complete_track():
    # Two cars passing (the v_nei closed-form case): drop every other frame of the faster one.
    # Its rows then stand for two frames each, so the integral still covers the whole time;
    # counted row by row it would come out half as large.
    f = np.arange(200)
    slow = steady(f, v=20.0, y=lane_centre(1), vid=2)
    same_frames = pd.DataFrame({"vehicle_id": [1], "start_frame": [0], "end_frame": [198]})
    full = features(steady(f, v=25.0), slow, feature_set="extended", windows=same_frames).loc[1]
    sparse_rows = steady(f, v=25.0).iloc[::2]
    sparse = features(sparse_rows, slow, feature_set="extended").loc[1]
    # Sums over 0.2 s steps instead of 0.1 s steps of a smooth integrand agree to ~1%.
    assert sparse["v_nei"] == pytest.approx(full["v_nei"], rel=0.02)
    assert sparse["v_nei_rate"] == pytest.approx(full["v_nei_rate"], rel=0.02)
    assert sparse["d_nei_min"] == pytest.approx(full["d_nei_min"], abs=1e-9)


def test_a_long_gap_splits_the_track_and_each_part_is_differentiated_alone():
    # 20 m/s, then 3 s unseen in which the car speeds up, then 30 m/s. Interpolating across
    # would invent a kink (jerk); split, each part is a constant-speed track: jerk 0.
    before = np.arange(0, 100)
    after = np.arange(130, 230)
    x_after = 5.0 + 20.0 * 10.0 + 25.0 * 3.0 + 30.0 * (after - 130) * DT
    car = vehicle(
        1,
        np.r_[before, after],
        x=np.r_[5.0 + 20.0 * before * DT, x_after],
        y=np.full(200, lane_centre(2)),
    )
    row = features(car).loc[1]
    assert row["j_p"] == pytest.approx(0.0, abs=1e-9)
    assert row["v_avg"] == pytest.approx(25.0, abs=1e-9)  # 100 rows at 20, 100 at 30
    plan = gap_plan(car["vehicle_id"].to_numpy(), car["frame"].to_numpy(), max_gap_frames=5)
    assert plan is not None and plan.n_splits == 1 and plan.n_filled == 0
    # With a rule that filled 3 s, the same track would not be steady.
    wide = compute_features(
        make_tracks(car), params=FeatureParams(lane_centres_m=PARAMS.lane_centres_m, max_gap_s=5.0)
    )
    assert wide["j_p"].iloc[0] > 0.1


def test_short_gaps_are_filled_for_the_filter_only():
    f = np.delete(np.arange(50), [10, 11, 30])
    tracks = make_tracks(steady(f))
    kin = smoothed_kinematics(tracks)
    assert len(kin) == len(f)  # filled frames never become rows
    np.testing.assert_allclose(kin["vx"], 25.0, atol=1e-9)
    plan = gap_plan(tracks.data["vehicle_id"].to_numpy(), tracks.data["frame"].to_numpy(),
                    max_gap_frames=5)  # fmt: skip
    assert plan is not None and plan.n_filled == 3 and plan.n_splits == 0
    assert plan.span[f == 9] == 3 and plan.span[f == 29] == 2 and plan.span.sum() == 50


def test_missing_lengths_warn_and_flag_the_rows_they_touch():
    f = np.arange(50)
    t = f * DT
    y = np.full(f.size, lane_centre(2))
    follower = vehicle(1, f, x=20.0 * t, y=y, length=4.5)
    leader = vehicle(2, f, x=30.0 + 20.0 * t, y=y, length=0.0)
    other = vehicle(3, f, x=20.0 * t, y=np.full(f.size, lane_centre(4)), length=4.5)
    with pytest.warns(MissingLengthWarning, match="1 of 3 vehicles have no length"):
        rows = features(follower, leader, other)
    # Without the leader's length the gap is front bumper to front bumper: 30 m, not 25.5.
    assert rows.loc[1, "s_front"] == pytest.approx(30.0, abs=1e-9)
    assert rows["lengths_missing"].to_dict() == {1: True, 2: True, 3: False}


def test_complete_lengths_do_not_warn():
    f = np.arange(30)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rows = features(steady(f), steady(f, vid=2, y=lane_centre(3)))
    assert not rows["lengths_missing"].any()
