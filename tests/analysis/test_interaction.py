"""2-D interaction measures (2-D TTC, ACT, DRAC, braking before a close follower) in closed form."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from trackfactory import lane_centre, make_tracks, vehicle

from analysis.features import TTC_CAP_S, FeatureParams, compute_features
from analysis.geometry import contact_time

FPS = 10.0
LENGTH, WIDTH = 4.5, 1.8  # [m] every car of trackfactory
PARAMS = FeatureParams(lane_centres_m=tuple((k, lane_centre(k)) for k in range(1, 6)))


def extended(tracks) -> pd.DataFrame:
    table = compute_features(tracks, params=PARAMS, feature_set="extended")
    return table.set_index("vehicle_id")


def pair(*, gap_m, closing, lateral_m, lateral_speed=0.0, seconds=4.1, v=25.0):
    """Ego (1) in lane 1; car 2 ahead ``gap_m`` bumper to bumper at t = 0, slower by
    ``closing``, ``lateral_m`` to the right of the ego's centre, moving toward it at
    ``lateral_speed``; car 2's lane is always 2."""
    f = np.arange(int(round(seconds * FPS)))
    t = f / FPS
    y0 = lane_centre(1)
    return make_tracks(
        vehicle(1, f, x=v * t, y=np.full(f.size, y0), lane=1),
        vehicle(
            2,
            f,
            x=gap_m + LENGTH + (v - closing) * t,
            y=y0 + lateral_m - lateral_speed * t,
            lane=2,
        ),
    )


def test_two_cars_in_different_lanes_with_overlapping_outlines():
    # 1.0 m apart laterally (widths 1.8: outlines overlap across), closing 5 m/s from 40 m to
    # 20 m over 4 s: the lane-based TTC sees no leader; the 2-D TTC is gap / 5, least 20/5.
    rows = extended(pair(gap_m=40.0, closing=5.0, lateral_m=1.0))
    ego = rows.loc[1]
    assert np.isnan(ego["ttc_min"])
    assert ego["ttc2d_min"] == pytest.approx(4.0, abs=1e-9)
    assert ego["act_min"] == pytest.approx(4.0, abs=1e-9)  # along one axis ACT is the TTC
    assert ego["drac_max"] == pytest.approx(5.0**2 / (2 * 20.0), abs=1e-9)  # Δv² / (2 gap)
    assert ego["tet2d3"] == 0.0
    assert rows.loc[2, "ttc2d_min"] == pytest.approx(4.0, abs=1e-9)  # symmetric


def test_lateral_cut_in_has_a_known_contact_time():
    # Car 2: 12.125 m ahead closing 2.5 m/s (along the road contact at 4.85 s), 3.5 m to the
    # side moving in at 0.5 m/s (lateral overlap from (3.5 - 1.8)/0.5 = 3.4 s to 10.6 s):
    # contact at 4.85 s from t = 0, so 4.85 - 2.9 s at the last frame. Its lane id stays 2.
    rows = extended(pair(gap_m=12.125, closing=2.5, lateral_m=3.5, lateral_speed=0.5, seconds=3.0))
    assert np.isnan(rows.loc[1, "ttc_min"])
    assert rows.loc[1, "ttc2d_min"] == pytest.approx(4.85 - 2.9, abs=1e-6)
    # Share under 3 s: 4.85 - t < 3 from t = 1.9 s on, frames 19..29 of 30.
    assert rows.loc[1, "tet2d3"] == pytest.approx(11 / 30, abs=1e-9)


def test_contact_time_closed_form_and_a_cut_in_that_passes_in_front():
    px = np.array([9.5, 9.5, 0.0, 30.0])
    py = np.array([3.5, 3.5, 0.5, 0.0])
    ux = np.array([-2.5, -2.5, 0.0, 1.0])
    uy = np.array([-1.7, -4.0, 0.0, 0.0])
    t, closing = contact_time(px, py, ux, uy, np.full(4, LENGTH), np.full(4, WIDTH))
    # 1: along the road at 2.0 s, across from 1.0 s to 3.12 s: contact at 2.0, decided along x.
    assert t[0] == pytest.approx(2.0) and closing[0] == pytest.approx(2.5)
    # 2: across only from 0.425 s to 1.325 s, gone before the gap along the road closes.
    assert np.isinf(t[1]) and closing[1] == 0.0
    assert t[2] == 0.0  # overlapping now
    assert np.isinf(t[3])  # opening


def test_act_on_a_constant_diagonal_approach():
    # Outline gaps g = 30 - 5 t along the road and b = 1.0 m across (never overlapping):
    # δ = hypot(g, b), dδ/dt = -5 g / δ, so ACT = δ² / (5 g), least at the last frame.
    rows = extended(pair(gap_m=30.0, closing=5.0, lateral_m=WIDTH + 1.0, seconds=3.0))
    g = 30.0 - 5.0 * 2.9
    assert rows.loc[1, "act_min"] == pytest.approx((g * g + 1.0) / (5.0 * g), abs=1e-6)
    assert rows.loc[1, "ttc2d_min"] == TTC_CAP_S  # they pass side by side
    assert rows.loc[1, "drac_max"] == 0.0
    assert rows.loc[1, "d_nei_min"] == pytest.approx(np.hypot(g, 1.0), abs=1e-6)


def braking(follower_gap_m: float | None):
    """Car 1 at 20 m/s brakes at 5 m/s² for 1 s at t = 5 s (one hard brake in 10 s); car 2
    follows ``follower_gap_m`` behind at 20 m/s (none when None)."""
    f = np.arange(100)
    t = f / FPS
    tb = np.clip(t - 5.0, 0.0, 1.0)
    x1 = 100.0 + 20.0 * t - 2.5 * tb**2 - 5.0 * np.maximum(t - 6.0, 0.0)
    y = np.full(f.size, lane_centre(2))
    cars = [vehicle(1, f, x=x1, y=y)]
    if follower_gap_m is not None:
        cars.append(vehicle(2, f, x=100.0 - LENGTH - follower_gap_m + 20.0 * t, y=y))
    return make_tracks(*cars)


def test_hard_braking_with_a_follower_within_one_second():
    close = extended(braking(follower_gap_m=16.0)).loc[1]  # 0.8 s behind at 20 m/s
    alone = extended(braking(follower_gap_m=None)).loc[1]
    far = extended(braking(follower_gap_m=40.0)).loc[1]  # 2 s behind
    assert close["hard_brake_rate"] == pytest.approx(6.0)  # one onset in 10 s = 6 /min
    assert close["brake_follower_rate"] == pytest.approx(6.0)
    assert alone["hard_brake_rate"] == pytest.approx(6.0)
    assert alone["brake_follower_rate"] == 0.0
    assert far["brake_follower_rate"] == 0.0
