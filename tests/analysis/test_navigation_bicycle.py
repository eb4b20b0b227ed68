"""Kinematic bicycle: analytic motions, the steering inverse round trip, sampled candidates."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.navigation.bicycle import BicycleParams, rollout, saturated_speed
from analysis.navigation.candidates import sample_candidates
from analysis.road import Road

ROAD3, ROAD2 = Road(lanes=3, lane_width=3.7), Road(lanes=2, lane_width=3.7)


def test_straight_constant_acceleration_matches_closed_form() -> None:
    n, dt = 30, 0.1
    r = rollout(0.0, 5.0, 0.0, 20.0, np.zeros((1, n)), np.full((1, n), 1.0), dt=dt)
    t = np.arange(n + 1) * dt
    np.testing.assert_allclose(r.v[0], 20.0 + t)
    # explicit Euler: x_k = sum_{j<k} v_j dt = 20 t + dt² k(k-1)/2
    k = np.arange(n + 1)
    np.testing.assert_allclose(r.x[0], 20.0 * t + dt * dt * k * (k - 1) / 2)
    np.testing.assert_allclose(r.y[0], 5.0)


def test_constant_steering_drives_a_circle_of_radius_l_over_tan_delta() -> None:
    params = BicycleParams(wheelbase=2.8, max_steer=0.5)
    delta, v, dt, n = 0.05, 10.0, 0.001, 20000
    r = rollout(0.0, 0.0, 0.0, v, np.full((1, n), delta), np.zeros((1, n)), dt=dt, params=params)
    radius = 2.8 / np.tan(delta)
    dist = np.hypot(r.x[0] - 0.0, r.y[0] - radius)  # centre at (0, R): the car turns to +y
    np.testing.assert_allclose(dist, radius, rtol=2e-3)


def test_speed_saturates_at_zero_and_resumes() -> None:
    accel = np.array([[-5.0, -5.0, -5.0, 2.0, 2.0]])
    v = saturated_speed(6.0, accel, 1.0, 50.0)
    # loop reference: v_k = max(0, v_{k-1} + a_k dt)
    ref = [6.0]
    for a in accel[0]:
        ref.append(max(0.0, ref[-1] + a))
    np.testing.assert_allclose(v[0], ref)


def test_lane_change_candidate_lands_in_the_target_lane() -> None:
    c = sample_candidates(
        x=0.0,
        y=float(ROAD3.lane_centre(2)),
        heading=0.0,
        speed=25.0,
        lane=2,
        road=ROAD3,
        horizon_s=5.0,
    )
    i = c.ids.index("left/T=3.0/a=+0.0")
    t = np.arange(c.states.y.shape[1]) * 0.1
    after = t >= 3.05
    np.testing.assert_allclose(c.states.y[i, after], ROAD3.lane_centre(1), atol=0.05)
    assert c.end_lane[i] == 1 and c.lane_offset[i] == -1
    assert abs(c.states.psi[i, -1]) < 1e-2  # straight again
    # minimum-jerk lane change peaks at 10/sqrt(3)·Δy/T² lateral acceleration
    lat = c.states.v[i, :-1] ** 2 * np.tan(c.states.steer[i]) / 2.8
    assert np.abs(lat).max() == pytest.approx(10 / np.sqrt(3) * 3.7 / 9.0, rel=0.05)
    assert c.feasible[i]


def test_sampler_never_leaves_the_road() -> None:
    c = sample_candidates(
        x=0.0, y=float(ROAD2.lane_centre(1)), heading=0.0, speed=25.0, lane=1, road=ROAD2
    )
    assert not any(i.startswith("left") for i in c.ids)
    assert set(c.end_lane.tolist()) <= {1, 2}
    assert len(c) == 8 * 3  # 8 accelerations × (keep + 2 right-change durations)
