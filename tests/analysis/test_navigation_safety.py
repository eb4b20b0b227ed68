"""The safety layer: the RSS distance in closed form and against a worst-case simulation, the
always-feasible emergency stop, the lateral rule, observed accelerations and their prediction,
the proper response and the rebuilt state of a closed-loop collision."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.navigation import (
    CandidateParams,
    Ego,
    Neighbor,
    NeighborScores,
    PlannerRoad,
    SafetyParams,
    Scene,
    evaluate,
    observed_acceleration,
    rss_min_gap,
    sample_candidates,
)
from analysis.navigation.collision import predict_constant_acceleration

P = SafetyParams()
ROAD = PlannerRoad(lanes=3, lane_width=3.7, speed_limit=29.06)
NEUTRAL = NeighborScores(s_tdbm=0.0, attention=(0.0, 0.0, 0.0, 0.0))
L = 4.8  # the default length [m]: centre-to-centre distance = bumper gap + L


def test_stated_parameters() -> None:
    assert (P.response_s, P.a_acc, P.b_min, P.b_max) == (0.2, 2.0, 8.0, 8.0)
    # the emergency stop brakes at b_min: the candidate set's hardest braking
    assert min(CandidateParams().accelerations) == -P.b_min


def test_rss_distance_by_hand() -> None:
    # v_r = 25, v_f = 20: 25·0.2 + ½·2·0.2² + (25 + 0.2·2)²/(2·8) − 20²/(2·8)
    assert float(rss_min_gap(25.0, 20.0)) == pytest.approx(5.0 + 0.04 + 40.3225 - 25.0)
    other = SafetyParams(response_s=0.5, a_acc=3.5, b_min=4.0, b_max=8.0)
    by_hand = 30 * 0.5 + 0.5 * 3.5 * 0.25 + (30 + 0.5 * 3.5) ** 2 / 8.0 - 30**2 / 16.0
    assert float(rss_min_gap(30.0, 30.0, other)) == pytest.approx(by_hand)
    assert float(rss_min_gap(10.0, 35.0)) == 0.0  # [·]₊: a much faster car ahead


def _worst_case_min_gap(gap0: float, v_r: float, v_f: float, p: SafetyParams) -> float:
    """Independent fine-step simulation of RSS's worst case: the front car brakes at b_max from
    t = 0; the rear accelerates at a_acc for ρ, then brakes at b_min; both to standstill."""
    dt = 1e-4
    t = np.arange(0.0, 20.0, dt)
    a_r = np.where(t < p.response_s, p.a_acc, -p.b_min)
    v_rear = np.maximum(v_r + np.cumsum(a_r) * dt, 0.0)
    v_front = np.maximum(v_f - p.b_max * (t + dt), 0.0)
    gap = gap0 + np.cumsum(v_front - v_rear) * dt
    return float(gap.min())


@pytest.mark.parametrize(("v_r", "v_f"), [(25.0, 25.0), (30.0, 20.0), (20.0, 21.0), (12.0, 0.0)])
def test_exactly_d_min_is_safe_and_half_a_metre_less_is_not(v_r: float, v_f: float) -> None:
    d = float(rss_min_gap(v_r, v_f))
    assert _worst_case_min_gap(d, v_r, v_f, P) > -0.01  # touches at most (integration error)
    assert _worst_case_min_gap(d - 0.5, v_r, v_f, P) < -0.45


@pytest.mark.parametrize("v", [12.0, 25.0])
def test_planner_at_d_min_is_not_in_emergency_and_brakes_below_it(v: float) -> None:
    """A leader in the ego's lane 3 m/s slower: at exactly d_min the state is safe; 0.5 m
    closer the RSS distance is violated and both costs brake at b_min (the proper response)."""
    d = float(rss_min_gap(v, v - 3.0))
    for gap, violated in ((d + 1e-9, False), (d - 0.5, True)):
        lead = Neighbor(id="lead", x=gap + L, y=5.55, speed=v - 3.0, scores=NEUTRAL)
        ev = evaluate(Scene(road=ROAD, ego=Ego(x=0.0, y=5.55, speed=v, lane=2), neighbors=[lead]))
        assert ev.rss_violated == (["lead"] if violated else [])
        for policy, b in ev.best.items():
            first = ev.candidates.states.accel[b, 0]
            if violated:
                assert first <= -P.b_min + 1e-9, (policy, ev.best_id(policy))
                assert ev.safety[policy].emergency
            else:
                assert not ev.safety[policy].emergency


@pytest.mark.parametrize("speed", np.round(np.arange(0.5, 35.01, 0.5), 2))
def test_emergency_stop_is_feasible_at_every_speed_and_offset(speed: float) -> None:
    """The hardest-braking keep candidate: feasible for 0.5-35 m/s and 0-0.5 m off the lane
    centre (either side), braking at 8 m/s² to a stop, within the steering limit and the
    lane."""
    stop = f"keep/a={-P.b_min:+.1f}"
    for offset in np.round(np.linspace(-0.5, 0.5, 11), 2):
        y = 5.55 + offset
        c = sample_candidates(x=0.0, y=y, heading=0.0, speed=speed, lane=2, road=ROAD)
        i = c.ids.index(stop)
        assert c.feasible[i], (speed, offset)
        v = c.states.v[i]
        assert np.allclose(v, np.maximum(speed - P.b_min * 0.1 * np.arange(v.size), 0.0))
        assert np.abs(c.states.steer[i]).max() < 0.5
        ys = c.states.y[i]
        assert ys.min() >= 3.7 + 0.95 - 1e-9 and ys.max() <= 7.4 - 0.95 + 1e-9  # in its lane
        # it moves toward the centre and never past it
        assert np.all(np.abs(ys - 5.55) <= abs(offset) + 1e-9)


def test_lateral_rule_makes_a_cut_in_a_leader() -> None:
    """A car in the next lane 5 m ahead (bumper gap), slower: not in the ego's path while it
    keeps its lane; moving toward the ego's lane at 2 m/s it is (its RSS distance is then
    violated and the ego brakes)."""
    for heading, violated in ((0.0, False), (np.arcsin(2.0 / 20.0), True)):
        # heading > 0 moves toward +y, i.e. toward the ego: the car is on its left (smaller y)
        nb = Neighbor(id="c", x=5.0 + L, y=1.85, speed=20.0, heading=heading, scores=NEUTRAL)
        ev = evaluate(Scene(road=ROAD, ego=Ego(x=0.0, y=5.55, speed=25.0, lane=2), neighbors=[nb]))
        assert ev.rss_violated == (["c"] if violated else [])


def test_observed_acceleration_over_the_last_half_second() -> None:
    t = np.round(np.arange(0.0, 2.01, 0.1), 2)
    v = np.where(t < 1.0, 20.0, 20.0 - 6.0 * (t - 1.0))  # steady, then braking at 6 m/s²
    hist = np.column_stack([t, 10.0 * t, np.full_like(t, 5.55), v])
    got = observed_acceleration([hist, hist[:1], None, hist[:11]])
    assert got == pytest.approx([-6.0, 0.0, 0.0, 0.0], abs=1e-9)
    hard = np.column_stack([t, 10.0 * t, np.full_like(t, 5.55), 30.0 - 20.0 * t])
    assert observed_acceleration([hard])[0] == -P.max_observed_accel  # clipped to b_max


def test_constant_acceleration_prediction_stops_and_stays() -> None:
    pred = predict_constant_acceleration(
        np.array([0.0]), np.array([5.55]), np.array([10.0]), np.array([0.0]),
        np.array([-5.0]), np.array([L]), np.array([1.9]), n_steps=30, dt=0.1,
    )  # fmt: skip
    t = np.arange(31) * 0.1
    s = np.where(t < 2.0, 10.0 * t - 2.5 * t**2, 10.0)  # stops after 2 s, 10 m on
    assert pred.x[0] == pytest.approx(s)
    assert pred.speed[0] == pytest.approx(np.maximum(10.0 - 5.0 * t, 0.0))


def test_rebuilt_seed_2000_state_of_c_brakes() -> None:
    """The state of situation (c), seed 2000, AutonoVi, 1.6 s before the ego ran into the risky
    car (recorded from the closed loop before the safety layer existed, which chose
    keep/a=+2.0 here): the risky car, half a lane over and reaching into the ego's lane, 2.3 m
    ahead of its bumper and braking at 6 m/s² (observed). Both costs must brake, not
    accelerate."""
    ego = Ego(x=597.050, y=1.409, speed=7.973, heading=0.0287, lane=1, accel=-2.0,
              steer=0.0086, desired_speed=29.06)  # fmt: skip
    nbrs = [
        Neighbor(id="risky", x=604.152, y=3.872, speed=5.127, heading=-0.010, accel=-6.0,
                 scores=NEUTRAL),
        Neighbor(id="slow3", x=618.172, y=9.25, speed=14.970, scores=NEUTRAL),
        Neighbor(id="slow1", x=626.698, y=5.55, speed=14.939, scores=NEUTRAL),
        Neighbor(id="f_careful.5", x=542.639, y=1.85, speed=18.403, scores=NEUTRAL),
    ]  # fmt: skip
    ev = evaluate(Scene(road=ROAD, ego=ego, neighbors=nbrs))
    assert ev.rss_violated == ["risky"]
    for policy, b in ev.best.items():
        assert ev.candidates.states.accel[b, 0] <= -P.b_min + 1e-9, ev.best_id(policy)
        assert ev.best_id(policy).startswith("keep/")
        assert ev.safety[policy].overridden  # the cost alone would accelerate
