"""The closed-form Savitzky–Golay filter against tabulated values, polynomials and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_coeffs, savgol_filter

from analysis.kinematics import POLYORDER, derivatives, savgol_window, track_bounds
from analysis.savgol import savgol_interp, savgol_matrix

# Every window the features use: 1.5 s at 10 Hz (NGSIM, SUMO) and 25 Hz (highD), and every
# shorter odd window a short track falls back to (down to POLYORDER + 2 = 5 samples).
WINDOWS = sorted({savgol_window(1.5, 10.0), savgol_window(1.5, 25.0), *range(5, 37, 2)})
DERIVS = (0, 1, 2, 3)
DELTAS = (0.1, 0.04)


def test_savgol_matrix_middle_row_is_savitzky_golay_table():
    # Savitzky & Golay (1964), cubic over 5 points: smoothing (-3, 12, 17, 12, -3) / 35 and
    # first derivative (1, -8, 0, 8, -1) / 12 per sample.
    np.testing.assert_allclose(
        savgol_matrix(5, 3)[2], np.array([-3, 12, 17, 12, -3]) / 35, rtol=0, atol=1e-14
    )
    np.testing.assert_allclose(
        savgol_matrix(5, 3, deriv=1)[2], np.array([1, -8, 0, 8, -1]) / 12, rtol=0, atol=1e-14
    )


@pytest.mark.parametrize("window", [5, 15, 37])
def test_savgol_matrix_differentiates_a_cubic_exactly_at_every_sample(window):
    dt = 0.1
    t = np.arange(window) * dt
    x = 2.0 - 3.0 * t + 0.5 * t**2 + 1.25 * t**3
    exact = {
        0: x,
        1: -3.0 + t + 3.75 * t**2,
        2: 1.0 + 7.5 * t,
        3: np.full(window, 7.5),
    }
    for deriv, want in exact.items():
        got = savgol_matrix(window, POLYORDER, deriv=deriv, delta=dt) @ x
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    assert not np.any(savgol_matrix(window, POLYORDER, deriv=4, delta=dt))


@pytest.mark.parametrize("delta", DELTAS)
@pytest.mark.parametrize("deriv", DERIVS)
@pytest.mark.parametrize("window", WINDOWS)
def test_savgol_matrix_equals_scipy(window, deriv, delta):
    ours = savgol_matrix(window, POLYORDER, deriv=deriv, delta=delta)
    interp = savgol_filter(
        np.eye(window), window, POLYORDER, deriv=deriv, delta=delta, axis=0, mode="interp"
    )
    scale = np.abs(interp).max()
    np.testing.assert_allclose(ours, interp, rtol=0, atol=1e-12 * scale)
    coeffs = savgol_coeffs(window, POLYORDER, deriv=deriv, delta=delta, use="dot")
    np.testing.assert_allclose(ours[window // 2], coeffs, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("deriv", DERIVS)
@pytest.mark.parametrize("window", [5, 7, 15, 37])
def test_savgol_interp_equals_scipy_mode_interp(window, deriv):
    rng = np.random.default_rng(window * 10 + deriv)
    for n in (window, window + 1, 3 * window + 2):
        y = np.cumsum(rng.normal(size=n))
        want = savgol_filter(y, window, POLYORDER, deriv=deriv, delta=0.1, mode="interp")
        got = savgol_interp(y, window, POLYORDER, deriv=deriv, delta=0.1)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.abs(want).max())


@pytest.mark.parametrize("deriv", DERIVS)
def test_derivatives_equal_scipy_per_track(deriv):
    # Tracks of every kind the concatenated filter handles: long (convolution + edges), exactly
    # one window, shorter than the window (even and odd lengths), and too short (NaN).
    rng = np.random.default_rng(deriv)
    lengths = [60, 15, 16, 14, 9, 6, 5, 4, 40]
    vid = np.repeat(np.arange(1, len(lengths) + 1), lengths)
    values = np.concatenate(
        [100.0 * k + np.cumsum(rng.normal(size=n)) for k, n in enumerate(lengths)]
    )
    starts, ends = track_bounds(vid)
    got = derivatives(values, starts, ends, window=15, fps=10.0, deriv=deriv)
    for s, e in zip(starts, ends, strict=True):
        n = int(e - s)
        w = min(15, n if n % 2 else n - 1)
        if w < POLYORDER + 2:
            assert np.isnan(got[s:e]).all()
            continue
        want = savgol_filter(values[s:e], w, POLYORDER, deriv=deriv, delta=0.1, mode="interp")
        np.testing.assert_allclose(got[s:e], want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"window": 6, "polyorder": 3}, "odd"),
        ({"window": 5, "polyorder": 5}, "polyorder"),
        ({"window": 5, "polyorder": 3, "deriv": -1}, "deriv"),
        ({"window": 5, "polyorder": 3, "delta": 0.0}, "delta"),
    ],
)
def test_savgol_matrix_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        savgol_matrix(**kwargs)


def _exact_matrix(window: int, polyorder: int, deriv: int) -> np.ndarray:
    """The same matrix in exact rational arithmetic (normal equations, unit sample spacing)."""
    from fractions import Fraction
    from math import perm

    half = window // 2
    p = polyorder + 1
    vander = [[Fraction(j - half) ** k for k in range(p)] for j in range(window)]
    gram = [[sum(row[a] * row[b] for row in vander) for b in range(p)] for a in range(p)]
    inv = [[Fraction(int(r == c)) for c in range(p)] for r in range(p)]
    for c in range(p):  # Gauss–Jordan: exact, the Gram matrix is positive definite
        pivot = gram[c][c]
        gram[c] = [v / pivot for v in gram[c]]
        inv[c] = [v / pivot for v in inv[c]]
        for r in range(p):
            if r != c and gram[r][c]:
                f = gram[r][c]
                gram[r] = [a - f * b for a, b in zip(gram[r], gram[c], strict=True)]
                inv[r] = [a - f * b for a, b in zip(inv[r], inv[c], strict=True)]
    fit = [
        [sum(inv[k][m] * vander[j][m] for m in range(p)) for j in range(window)] for k in range(p)
    ]
    rows = [
        [
            sum(
                perm(k, deriv) * Fraction(i - half) ** (k - deriv) * fit[k][j]
                for k in range(deriv, p)
            )
            for j in range(window)
        ]
        for i in range(window)
    ]
    return np.array([[float(v) for v in row] for row in rows])


@pytest.mark.parametrize("deriv", DERIVS)
@pytest.mark.parametrize("window", [5, 15, 37])
def test_savgol_matrix_equals_exact_rational_matrix(window, deriv):
    exact = _exact_matrix(window, POLYORDER, deriv)
    ours = savgol_matrix(window, POLYORDER, deriv=deriv)
    # A few units in the last place of the largest entry (scipy's own is up to ~2e-14 off).
    np.testing.assert_allclose(ours, exact, rtol=0, atol=5e-15 * np.abs(exact).max())
