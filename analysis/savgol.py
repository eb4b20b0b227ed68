"""Savitzky–Golay filters from their closed form, without importing :mod:`scipy.signal`.

A Savitzky–Golay filter fits a polynomial of degree ``p`` by least squares to the ``w`` samples
of a window and reads the fit (or its derivative) at one sample. With the sample positions
``u_j = (j − h) / h`` (``h = w // 2``, so ``u`` spans [−1, 1] and the Vandermonde matrix stays
well conditioned) and ``V[j, k] = u_j^k``, the coefficients of the fit to ``y`` are
``c = (VᵀV)⁻¹ Vᵀ y``, computed here as ``R⁻¹ Qᵀ y`` from ``V = QR``. Differentiating
``Σ_k c_k u^k`` ``d`` times in time (``du/dt = 1 / (h·Δt)``) and evaluating at every ``u_i``
gives one ``w × w`` matrix, :func:`savgol_matrix`:

- its middle row is the ordinary filter (what ``scipy.signal.savgol_coeffs(..., use="dot")``
  returns), applied by convolution to every sample with a full window around it;
- its first and last ``h`` rows are scipy's ``mode="interp"`` treatment of the ends: the
  polynomial fitted to the first (last) window, evaluated at the samples before (after) the
  middle one.

Importing :mod:`scipy.signal` costs about a second of start-up, for a 15 × 15 matrix; this
module needs only numpy. ``tests/analysis/test_savgol.py`` checks it against scipy for every
window, order and derivative the features use.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from analysis.errors import InputError

__all__ = ["savgol_interp", "savgol_matrix"]


@lru_cache(maxsize=128)
def _matrix(window: int, polyorder: int, deriv: int, delta: float) -> np.ndarray:
    half = window // 2
    u = (np.arange(window) - half) / half
    powers = np.arange(polyorder + 1)
    vander = u[:, None] ** powers
    q, r = np.linalg.qr(vander)
    fit = np.linalg.solve(r, q.T)  # (p + 1, w): polynomial coefficients from the samples
    # d^deriv/du^deriv of u^k is k!/(k - deriv)! · u^(k - deriv), zero for k < deriv.
    falling = np.ones(polyorder + 1)
    for m in range(deriv):
        falling *= powers - m
    exponent = np.clip(powers - deriv, 0, None)
    at_samples = np.where(powers >= deriv, falling * u[:, None] ** exponent, 0.0)
    out = at_samples @ fit / (half * delta) ** deriv
    out.setflags(write=False)
    return out


def savgol_matrix(window: int, polyorder: int, *, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """The ``window × window`` matrix of a Savitzky–Golay fit and its derivative.

    ``(M @ y)[i]`` is the ``deriv``-th time derivative, at sample ``i``, of the degree-
    ``polyorder`` least-squares polynomial through the ``window`` samples ``y`` spaced ``delta``
    apart. Row ``window // 2`` is the interior filter; the rows before and after it are the
    ``mode="interp"`` values at a track's first and last samples (module docstring).

    Parameters
    ----------
    window : int
        Window length [samples]; odd and greater than ``polyorder``.
    polyorder : int
        Degree of the fitted polynomial (≥ 0).
    deriv : int, default 0
        Order of the derivative (0 smooths); above ``polyorder`` the result is zero.
    delta : float, default 1.0
        Sample spacing [s]; derivatives are per ``delta``\\ ^deriv.

    Returns
    -------
    ndarray of shape (window, window), read-only
        In units of [1/s^deriv] when ``delta`` is in seconds.
    """
    if window < 1 or window % 2 == 0:
        raise InputError(f"`window` must be a positive odd number of samples; got {window}")
    if not 0 <= polyorder < window:
        raise InputError(f"`polyorder` must be in [0, window); got {polyorder} for {window}")
    if deriv < 0:
        raise InputError(f"`deriv` must be >= 0; got {deriv}")
    if not delta > 0:
        raise InputError(f"`delta` must be > 0; got {delta}")
    if window == 1:
        return np.ones((1, 1)) if deriv == 0 else np.zeros((1, 1))
    return _matrix(int(window), int(polyorder), int(deriv), float(delta))


def savgol_interp(
    values: np.ndarray, window: int, polyorder: int, *, deriv: int = 0, delta: float = 1.0
) -> np.ndarray:
    """Filter one track: interior by convolution, the ends by the fitted edge windows.

    Equal to ``scipy.signal.savgol_filter(values, window, polyorder, deriv=deriv,
    delta=delta, mode="interp")`` for a 1-D ``values`` of at least ``window`` samples.

    Parameters
    ----------
    values : ndarray of shape (n,)
        Samples spaced ``delta`` apart, ``n >= window``.
    window, polyorder, deriv, delta
        As in :func:`savgol_matrix`.

    Returns
    -------
    ndarray of shape (n,)
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or len(values) < window:
        raise InputError(
            f"`values` must be 1-D with at least `window` = {window} samples; got shape "
            f"{values.shape}"
        )
    m = savgol_matrix(window, polyorder, deriv=deriv, delta=delta)
    half = window // 2
    out = np.convolve(values, m[half, ::-1], mode="same")
    out[:half] = m[:half] @ values[:window]
    out[len(values) - half :] = m[half + 1 :] @ values[-window:]
    return out
