"""Proximity costs at hand-checked distances, the paper-literal formula, and the cost kernel."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.navigation.costs import (
    PLACE_AHEAD,
    PLACE_BEHIND,
    PLACE_BESIDE,
    ProximityParams,
    attention_weight,
    autonovi_proximity,
    effective_distance,
    proximity_integrals,
    relative_place,
    risk_weight,
    tdbm_proximity,
)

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


def test_relative_place_ahead_behind_beside() -> None:
    dx = np.array([10.0, -10.0, 2.0, 20.0, 0.0])
    dy = np.array([0.0, 0.5, 3.7, 3.7, -3.7])
    got = relative_place(dx, dy, lane_width=3.7, beside_band=6.0)
    want = [PLACE_AHEAD, PLACE_BEHIND, PLACE_BESIDE, PLACE_AHEAD, PLACE_BESIDE]
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("literal", [False, True])
def test_kernel_equals_elementwise_reference(literal: bool) -> None:
    """The in-place vectorised kernel gives the same integrals as a plain loop."""
    rng = np.random.default_rng(3)
    k, n, t, dt, lw = 7, 5, 9, 0.1, 3.7
    params = ProximityParams(d_t=12.0, d_t2=30.0, lateral_scale=4.0, paper_literal=literal)
    ex, ey = rng.uniform(-5, 5, (k, t)), rng.uniform(0, 11, (k, t))
    nx, ny = rng.uniform(-40, 40, (n, t)), rng.uniform(0, 11, (n, t))
    place_w = rng.uniform(-1, 1, (n, 3))
    far_w = rng.uniform(-1, 1, n)
    got, auto = proximity_integrals(
        ex, ey, nx, ny, place_w, far_w, dt=dt, lane_width=lw, params=params, f_vehicle=7.0
    )
    want = np.zeros(k)
    want_auto = np.zeros(k)
    for a in range(k):
        for b in range(n):
            for s in range(t):
                dx, dy = nx[b, s] - ex[a, s], ny[b, s] - ey[a, s]
                d = float(effective_distance(np.array(dx), np.array(dy), 4.0))
                r = int(relative_place(np.array(dx), np.array(dy), lane_width=lw, beside_band=6.0))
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
