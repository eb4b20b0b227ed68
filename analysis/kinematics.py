"""Smoothed derivatives of positions: velocity, acceleration and jerk of every vehicle.

Raw positions (NGSIM above all) are noisy, and their third differences are meaningless
(Punzo et al. 2011; Montanino & Punzo 2015), so every derivative here comes from a
Savitzky–Golay filter: a local cubic fitted over a window of about 1.5 s.

The filter is linear, so all vehicles are done at once: one convolution over the concatenated
rows gives every interior sample, and the first and last half-window of each track are
overwritten with scipy's own edge fit (``mode="interp"``) written as a small matrix applied to
every track's first (last) window together. The result equals calling
:func:`scipy.signal.savgol_filter` on each vehicle separately (``bench/features.py`` checks it).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd
from scipy.signal import savgol_coeffs, savgol_filter

from analysis.tracks import Tracks

__all__ = [
    "POLYORDER",
    "derivatives",
    "savgol_gain",
    "savgol_window",
    "smoothed_kinematics",
    "track_bounds",
]

#: Degree of the local polynomial: cubic, the lowest whose third derivative is not zero.
POLYORDER = 3


def savgol_window(window_s: float, fps: float) -> int:
    """The odd number of samples closest to ``window_s`` seconds, and at least ``POLYORDER + 2``.

    Parameters
    ----------
    window_s : float
        Smoothing window [s]; must be > 0.
    fps : float
        Sampling rate [Hz].
    """
    if not window_s > 0:
        raise ValueError(f"`smooth_window_s` must be > 0; got {window_s}")
    n = int(round(window_s * fps))
    if n % 2 == 0:
        n += 1 if window_s * fps >= n else -1
    return max(n, POLYORDER + 2)


def savgol_gain(omega: float, *, window: int, fps: float, deriv: int) -> float:
    """Gain of the Savitzky–Golay ``deriv``-th derivative at angular frequency ``omega``.

    The interior filter applied to ``sin(ωt)`` gives ``G · ω^deriv · sin(ωt + phase)``; this
    returns ``G`` (1 would be a perfect differentiator). Tests use it to state the filter's
    attenuation of an analytic trajectory exactly.

    Parameters
    ----------
    omega : float
        Angular frequency [rad/s].
    window : int
        Filter length [samples].
    fps : float
        Sampling rate [Hz].
    deriv : int
        Order of the derivative.
    """
    dt = 1.0 / fps
    c = savgol_coeffs(window, POLYORDER, deriv=deriv, delta=dt, use="dot")
    k = np.arange(window) - window // 2
    response = np.sum(c * np.exp(1j * omega * k * dt))
    return float(np.abs(response) / omega**deriv)


def track_bounds(vehicle_id: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) row of each vehicle in rows sorted by vehicle."""
    change = np.flatnonzero(vehicle_id[1:] != vehicle_id[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(vehicle_id)]))
    return starts, ends


@lru_cache(maxsize=64)
def _edge_operators(window: int, deriv: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Matrices giving scipy's ``mode="interp"`` edge values from a track's first/last window."""
    eye = np.eye(window)
    response = savgol_filter(eye, window, POLYORDER, deriv=deriv, delta=dt, axis=0, mode="interp")
    half = window // 2
    return response[:half].copy(), response[window - half :].copy()


def derivatives(
    values: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    *,
    window: int,
    fps: float,
    deriv: int,
) -> np.ndarray:
    """Savitzky–Golay derivative of every track in a concatenated array.

    Parameters
    ----------
    values : ndarray of shape (n_rows,)
        Samples of all tracks, each track contiguous.
    starts, ends : ndarray of shape (n_tracks,)
        Row range of each track (end exclusive).
    window : int
        Filter length [samples], odd, > ``POLYORDER``.
    fps : float
        Sampling rate [Hz].
    deriv : int
        Order of the derivative (0 smooths).

    Returns
    -------
    ndarray of shape (n_rows,)
        The derivative [unit/s^deriv]; NaN for tracks shorter than ``POLYORDER + 2`` samples.
        Tracks shorter than ``window`` use the longest odd window that fits them.
    """
    dt = 1.0 / fps
    lengths = ends - starts
    # Work relative to each track's first sample: a derivative does not change, and smaller
    # magnitudes keep digits that the filter's cancelling terms would lose (positions of
    # hundreds of metres against jerks of a few mm/s³).
    origin = np.repeat(values[starts], lengths)
    values = values - origin
    out = np.full(values.shape, np.nan)
    coeffs = savgol_coeffs(window, POLYORDER, deriv=deriv, delta=dt)
    if len(values) >= window:  # else every track is short and takes the loop below
        out[:] = np.convolve(values, coeffs, mode="same")
    half = window // 2
    full = lengths >= window
    if full.any():
        lead, tail = _edge_operators(window, deriv, dt)
        s, e = starts[full], ends[full]
        idx = np.arange(window)
        first = values[s[:, None] + idx]
        last = values[(e - window)[:, None] + idx]
        out[s[:, None] + np.arange(half)] = first @ lead.T
        out[(e - half)[:, None] + np.arange(half)] = last @ tail.T
    # Short tracks: too few to vectorise usefully (a handful per recording), so one call each.
    for s, e in zip(starts[~full], ends[~full], strict=True):
        n = int(e - s)
        w = n if n % 2 else n - 1
        if w < POLYORDER + 2:
            out[s:e] = np.nan
            continue
        out[s:e] = savgol_filter(values[s:e], w, POLYORDER, deriv=deriv, delta=dt, mode="interp")
    return out + origin if deriv == 0 else out


@dataclass(frozen=True)
class _Columns:
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    jx: np.ndarray
    jy: np.ndarray


def _kinematics(tracks: Tracks, window_s: float) -> _Columns:
    d = tracks.data
    starts, ends = track_bounds(d["vehicle_id"].to_numpy())
    window = savgol_window(window_s, tracks.fps)
    x = d["x"].to_numpy()
    y = d["y"].to_numpy()

    def der(v: np.ndarray, k: int) -> np.ndarray:
        return derivatives(v, starts, ends, window=window, fps=tracks.fps, deriv=k)

    return _Columns(der(x, 1), der(y, 1), der(x, 2), der(y, 2), der(x, 3), der(y, 3))


def smoothed_kinematics(tracks: Tracks, *, window_s: float = 1.5) -> pd.DataFrame:
    """Velocity, acceleration and jerk of every row, from Savitzky–Golay derivatives.

    Parameters
    ----------
    tracks : Tracks
        Canonical tracks.
    window_s : float, default 1.5
        Smoothing window [s].

    Returns
    -------
    DataFrame aligned with ``tracks.data`` rows
        ``vx, vy`` [m/s], ``ax, ay`` [m/s²], ``jx, jy`` [m/s³] (``x`` along the road, ``y``
        lateral), ``speed`` [m/s] and ``heading`` [rad, 0 = along +x, positive towards +y].
    """
    k = _kinematics(tracks, window_s)
    return pd.DataFrame(
        {
            "vx": k.vx,
            "vy": k.vy,
            "ax": k.ax,
            "ay": k.ay,
            "jx": k.jx,
            "jy": k.jy,
            "speed": np.hypot(k.vx, k.vy),
            "heading": np.arctan2(k.vy, k.vx),
        },
        index=tracks.data.index,
    )
