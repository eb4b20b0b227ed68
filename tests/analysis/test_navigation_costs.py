"""Proximity costs at hand-checked distances, the paper-literal formula, and the cost kernel."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.navigation.candidates import sample_candidates
from analysis.navigation.collision import predict_constant_velocity
from analysis.navigation.costs import (
    PLACE_AHEAD,
    PLACE_BEHIND,
    PLACE_BESIDE,
    ProximityParams,
    attention_weight,
    autonovi_proximity,
    cost_field,
    effective_distance,
    proximity_integrals,
    risk_weight,
    tdbm_proximity,
)
from analysis.road import Road

D_T, D_T2 = 10.0, 30.0


def fixed(d: float, b_r: float = 0.8, b_far: float = 0.4, rho: float = 0.5) -> float:
    return float(tdbm_proximity(np.array(d), b_r, b_far, rho, d_t=D_T, d_t2=D_T2))


@pytest.mark.parametrize(
    ("d", "expected"),
    [
        (0.0, 0.5 * 0.8),  # B_r at contact
        (5.0, 0.5 * (0.4 + 0.4 * 0.5)),  # halfway down the first ramp
        (10.0, 0.5 * 0.4),  # B_far at d_t
        (20.0, 0.5 * 0.4 * 0.5),  # halfway down the second ramp (fixed denominator d_t2 - d_t)
        (30.0, 0.0),
        (31.0, 0.0),
        (1e6, 0.0),
    ],
)
def test_tdbm_fixed_values_at_hand_checked_distances(d: float, expected: float) -> None:
    assert fixed(d) == pytest.approx(expected, abs=1e-12)


def test_tdbm_fixed_is_continuous_at_both_thresholds() -> None:
    eps = 1e-9
    assert fixed(D_T - eps) == pytest.approx(fixed(D_T + eps), abs=1e-8)
    assert fixed(D_T2 - eps) == pytest.approx(0.0, abs=1e-8)


def test_tdbm_fixed_is_zero_beyond_d_t2_for_any_weights() -> None:
    rng = np.random.default_rng(0)
    d = rng.uniform(D_T2, 500.0, 1000)
    c = tdbm_proximity(d, rng.uniform(0, 1, 1000), rng.uniform(0, 1, 1000), 1.0, d_t=D_T, d_t2=D_T2)
    assert (c == 0.0).all()


def test_tdbm_fixed_is_monotone_in_risk_and_in_distance() -> None:
    s = np.linspace(-8.0, 8.0, 81)  # safe drivers have high S_TDBM
    rho = risk_weight(s)
    assert (np.diff(rho) < 0).all() and (rho > 0).all() and (rho < 1).all()
    costs = np.array([fixed(7.0, rho=r) for r in rho])
    assert (np.diff(costs) < 0).all()  # safer neighbour -> lower cost at the same distance
    d = np.linspace(0.0, D_T2, 301)
    c = tdbm_proximity(d, 0.8, 0.4, 0.5, d_t=D_T, d_t2=D_T2)
    assert (np.diff(c) <= 1e-15).all()  # never grows with distance when B_r >= B_far


def test_risk_and_attention_transforms() -> None:
    assert risk_weight(0.0) == pytest.approx(0.5)
    assert risk_weight(-4.0, 2.0) == pytest.approx(1 / (1 + np.exp(-2.0)))
    np.testing.assert_allclose(attention_weight([-2, -1, 0, 1, 2, 5]), [0, 0.25, 0.5, 0.75, 1, 1])


def test_paper_literal_reproduces_the_printed_formula() -> None:
    s, b_r, b_far = -1.5, 1.2, -0.4  # raw S_TDBM and attentions on -2..2

    def paper(d: float) -> float:  # the equation of paper §V typed in directly
        if d >= D_T2:
            return 0.0
        if d > D_T:
            return s * b_far * (D_T2 - d) / D_T2
        return s * ((D_T - d) * (b_r - b_far) / D_T + b_far)

    for d in [0.0, 2.5, 5.0, 9.999, 10.0, 10.001, 17.0, 29.9, 30.0, 45.0]:
        got = tdbm_proximity(np.array(d), b_r, b_far, s, d_t=D_T, d_t2=D_T2, paper_literal=True)
        assert float(got) == pytest.approx(paper(d), abs=1e-12)
    # ... including the defect the fix removes: a jump of S·B_far·d_t/d_t2 at d_t.
    at = tdbm_proximity(np.array(D_T), b_r, b_far, s, d_t=D_T, d_t2=D_T2, paper_literal=True)
    after = tdbm_proximity(
        np.array(D_T + 1e-9), b_r, b_far, s, d_t=D_T, d_t2=D_T2, paper_literal=True
    )
    assert float(at - after) == pytest.approx(s * b_far * D_T / D_T2, abs=1e-6)


def test_autonovi_proximity_is_f_times_exp_minus_d() -> None:
    np.testing.assert_allclose(autonovi_proximity([0.0, 1.0, 5.0], 50.0), 50 * np.exp([0, -1, -5]))


@pytest.mark.parametrize("literal", [False, True])
def test_kernel_equals_elementwise_reference(literal: bool) -> None:
    """The in-place vectorised kernel gives the same integrals as a plain loop."""
    rng = np.random.default_rng(3)
    k, n, t, dt, road = 7, 5, 9, 0.1, Road(lanes=3, lane_width=3.7)
    params = ProximityParams(d_t=12.0, d_t2=30.0, lateral_scale=4.0, paper_literal=literal)
    ex, ey = rng.uniform(-5, 5, (k, t)), rng.uniform(0, 11, (k, t))
    nx, ny = rng.uniform(-40, 40, (n, t)), rng.uniform(0, 11, (n, t))
    place_w = rng.uniform(-1, 1, (n, 3))
    far_w = rng.uniform(-1, 1, n)
    got, auto = proximity_integrals(
        ex, ey, nx, ny, place_w, far_w, dt=dt, road=road, params=params, f_vehicle=7.0
    )
    want = np.zeros(k)
    want_auto = np.zeros(k)
    for a in range(k):
        for b in range(n):
            for s in range(t):
                dx, dy = nx[b, s] - ex[a, s], ny[b, s] - ey[a, s]
                d = float(effective_distance(np.array(dx), np.array(dy), 4.0))
                r = int(road.relative_place(dx, dy, beside_band=6.0))
                want[a] += dt * float(
                    tdbm_proximity(
                        np.array(d),
                        place_w[b, r],
                        far_w[b],
                        1.0,
                        d_t=12.0,
                        d_t2=30.0,
                        paper_literal=literal,
                    )
                )
                want_auto[a] += dt * 7.0 * np.exp(-d)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)  # float32 kernel
    np.testing.assert_allclose(auto, want_auto, rtol=1e-5, atol=1e-15)


def test_proximity_params_reject_bad_thresholds() -> None:
    with pytest.raises(ValueError, match="d_t < d_t2"):
        ProximityParams(d_t=20.0, d_t2=10.0)


def _scene_for_the_field() -> tuple[Road, ProximityParams, np.ndarray, np.ndarray, dict]:
    """A planner scene: the default candidates of an ego in lane 2 of 3 and five neighbours,
    predicted at constant velocity, placed so the horizon has every place within d_t."""
    road = Road(lanes=3, lane_width=3.6)
    params = ProximityParams(d_t=14.0, d_t2=33.0, lateral_scale=4.5, beside_band=5.5)
    y2 = float(road.lane_centre(2))
    cands = sample_candidates(x=0.0, y=y2, heading=0.0, speed=24.0, lane=2, road=road)
    ex, ey = cands.states.x[:, 1:], cands.states.y[:, 1:]
    n_steps = ex.shape[1]
    nbr = {  # x [m], y [m], speed [m/s]: ahead, behind, beside (left, right), far ahead
        "x": np.array([9.3, -8.1, 1.7, -2.9, 27.4]),
        "y": np.array([y2 + 0.2, y2 - 0.3, road.lane_centre(1), road.lane_centre(3), y2]),
        "speed": np.array([21.5, 25.2, 23.4, 24.6, 20.1]),
    }
    zeros = np.zeros(5)
    pred = predict_constant_velocity(
        nbr["x"], nbr["y"], nbr["speed"], zeros, zeros + 4.8, zeros + 1.9,
        n_steps=n_steps, dt=0.1,
    )  # fmt: skip
    rng = np.random.default_rng(11)
    weights = {"place": rng.uniform(0.1, 1.0, (5, 3)), "far": rng.uniform(0.05, 0.5, 5)}
    return road, params, ex, ey, {"nx": pred.x[:, 1:], "ny": pred.y[:, 1:], **weights}


@pytest.mark.parametrize("literal", [False, True])
def test_cost_field_at_a_candidates_positions_is_the_kernels_cost(literal: bool) -> None:
    """The cost map is the field the kernel integrates: sampled at the ego positions of every
    candidate, step by step, it gives the kernel's per-step cost, and dt times its sum over the
    steps the kernel's integral (float32 kernel vs float64 field)."""
    road, params, ex, ey, s = _scene_for_the_field()
    params = ProximityParams(**{**params.__dict__, "paper_literal": literal})
    k, t = ex.shape
    # The scene exercises the rule: every place occurs within d_t somewhere on the horizon.
    dx = s["nx"][None] - ex[:, None]
    dy = s["ny"][None] - ey[:, None]
    near = effective_distance(dx, dy, params.lateral_scale) < params.d_t
    places = road.relative_place(dx, dy, beside_band=params.beside_band)[near]
    assert {PLACE_AHEAD, PLACE_BEHIND, PLACE_BESIDE} <= set(places.tolist())
    field = np.stack(
        [
            cost_field(ex[:, j], ey[:, j], s["nx"][:, j], s["ny"][:, j], s["place"], s["far"],
                       road=road, params=params)
            for j in range(t)
        ],
        axis=1,
    )  # fmt: skip
    assert field.shape == (k, t) and (field > 0).any()
    for j in range(t):  # per step: the kernel over one step with dt = 1
        step, _ = proximity_integrals(
            ex[:, j : j + 1], ey[:, j : j + 1], s["nx"][:, j : j + 1], s["ny"][:, j : j + 1],
            s["place"], s["far"], dt=1.0, road=road, params=params,
        )  # fmt: skip
        np.testing.assert_allclose(step, field[:, j], rtol=1e-5, atol=1e-6)
    total, _ = proximity_integrals(
        ex, ey, s["nx"], s["ny"], s["place"], s["far"], dt=0.1, road=road, params=params
    )
    np.testing.assert_allclose(total, 0.1 * field.sum(axis=1), rtol=1e-5, atol=1e-6)


def test_cost_field_hand_values() -> None:
    """One neighbour 8 m ahead in the ego's lane, and the same one beside: c = ρB_r-ramp."""
    road, params = Road(lanes=3, lane_width=3.7), ProximityParams(d_t=15.0, d_t2=35.0)
    place_w, far_w = np.array([[0.6, 0.3, 0.9]]), np.array([0.2])
    # ahead, d = 8: B_far + (B_ahead - B_far)(d_t - d)/d_t = 0.2 + 0.4 * 7/15
    got = cost_field(np.array([0.0]), np.array([5.55]), np.array([8.0]), np.array([5.55]),
                     place_w, far_w, road=road, params=params)  # fmt: skip
    assert float(got[0]) == pytest.approx(0.2 + 0.4 * 7.0 / 15.0)
    # beside (one lane over, 2 m along): d = hypot(2, 5 * 3.7) = 18.61 > d_t: far ramp only
    d = float(np.hypot(2.0, 5.0 * 3.7))
    got = cost_field(np.array([0.0]), np.array([5.55]), np.array([2.0]), np.array([1.85]),
                     place_w, far_w, road=road, params=params)  # fmt: skip
    assert float(got[0]) == pytest.approx(0.2 * (35.0 - d) / 20.0)
    # beside and near (κ = 1): B_beside's ramp, not B_ahead's
    near = ProximityParams(d_t=15.0, d_t2=35.0, lateral_scale=1.0)
    d = float(np.hypot(2.0, 3.7))
    got = cost_field(np.array([0.0]), np.array([5.55]), np.array([2.0]), np.array([1.85]),
                     place_w, far_w, road=road, params=near)  # fmt: skip
    assert float(got[0]) == pytest.approx(0.2 + (0.9 - 0.2) * (15.0 - d) / 15.0)
    assert cost_field(np.zeros(4), np.zeros(4), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                      np.zeros(0), road=road).tolist() == [0.0] * 4  # fmt: skip
