"""Smoothed derivatives of positions: velocity, acceleration and jerk of every vehicle.

Raw positions (NGSIM above all) are noisy, and their third differences are meaningless
(Punzo et al. 2011; Montanino & Punzo 2015), so every derivative here comes from a
Savitzky–Golay filter: a local cubic fitted over a window of about 1.5 s.

The filter is linear, so all vehicles are done at once: one convolution over the concatenated
rows gives every interior sample, and the first and last half-window of each track are
overwritten with scipy's own edge fit (``mode="interp"``) written as a small matrix applied to
every track's first (last) window together. The result equals calling
:func:`scipy.signal.savgol_filter` on each vehicle separately (``bench/features.py`` checks it).
The filter matrices come from :mod:`analysis.savgol` (the closed form; importing
``scipy.signal`` would cost a second of every command's start-up).

Gaps. The filter assumes evenly spaced samples, so a track with missing frames is never fed
to it as it stands (one dropped sample would turn a steady car's jerk from 0 into metres per
second cubed). The rule (:func:`gap_plan`): a gap of up to ``max_gap_s`` seconds of missing
frames is filled by linear interpolation *for the filter only* (the filled frames never become
rows); a longer gap splits the track into segments, each differentiated on its own as if it
were a track. Every row also carries its *span*, the frames it stands for: 1, or the frames up
to the next row across a filled gap, so integrals over time stay integrals over time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.savgol import savgol_interp, savgol_matrix
from analysis.tracks import Tracks

__all__ = [
    "DEFAULT_MAX_GAP_S",
    "POLYORDER",
    "GapPlan",
    "derivatives",
    "gap_plan",
    "savgol_gain",
    "savgol_window",
    "smoothed_kinematics",
    "track_bounds",
]

#: Degree of the local polynomial: cubic, the lowest whose third derivative is not zero.
POLYORDER = 3

#: Longest run of missing frames filled by interpolation for the filter [s] (see module doc).
#: Linear interpolation over a gap of T seconds errs by at most ``a·T²/8`` for a car
#: accelerating at ``a``: 0.09 m at 3 m/s² over 0.5 s, the size of NGSIM's position noise.
DEFAULT_MAX_GAP_S = 0.5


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
        raise InputError(f"`smooth_window_s` must be > 0; got {window_s}")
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
    c = savgol_matrix(window, POLYORDER, deriv=deriv, delta=dt)[window // 2]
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
    response = savgol_matrix(window, POLYORDER, deriv=deriv, delta=dt)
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
    coeffs = savgol_matrix(window, POLYORDER, deriv=deriv, delta=dt)[window // 2, ::-1]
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
        out[s:e] = savgol_interp(values[s:e], w, POLYORDER, deriv=deriv, delta=dt)
    return out + origin if deriv == 0 else out


@dataclass(frozen=True)
class GapPlan:
    """How the rows of a site are laid out for the filter when tracks have missing frames.

    Attributes
    ----------
    position : ndarray of int64, shape (n_rows,)
        Index of each row in the filled layout (rows plus the interpolated frames).
    starts, ends : ndarray of int64, shape (n_segments,)
        Segments of the filled layout (end exclusive): tracks, cut where a gap is too long.
    span : ndarray of int64, shape (n_rows,)
        Frames each row stands for: the frames up to the next row when the gap after it is
        filled, else 1.
    n_filled : int
        Frames interpolated for the filter.
    n_splits : int
        Gaps too long to fill, each of which cut a track in two.
    """

    position: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    span: np.ndarray
    n_filled: int
    n_splits: int

    def fill(self, values: np.ndarray) -> np.ndarray:
        """``values`` of the rows on the filled layout, linearly interpolated in the gaps."""
        n_out = int(self.ends[-1]) if len(self.ends) else 0
        out = np.empty(n_out)
        out[self.position] = values
        filled = np.ones(n_out, dtype=bool)
        filled[self.position] = False
        if filled.any():
            # Each filled slot lies between two rows of the same track: interpolate on the
            # layout index, which increases with (vehicle, frame).
            out[filled] = np.interp(np.flatnonzero(filled), self.position, values)
        return out


def gap_plan(vehicle_id: np.ndarray, frame: np.ndarray, *, max_gap_frames: int) -> GapPlan | None:
    """The filled layout of rows sorted by (vehicle, frame), or None when no track has a gap.

    Parameters
    ----------
    vehicle_id, frame : ndarray of int64, shape (n_rows,)
        Sorted by (vehicle, frame), frames strictly increasing within a vehicle.
    max_gap_frames : int
        Longest run of missing frames that is filled (``max_gap_s · fps``, rounded down).
    """
    same = vehicle_id[1:] == vehicle_id[:-1]
    step = np.diff(frame)
    gap = same & (step > 1)
    if not gap.any():
        return None
    fill = gap & (step - 1 <= max_gap_frames)
    split = gap & ~fill
    inserted = np.where(fill, step - 1, 0)
    n = len(frame)
    position = np.arange(n) + np.concatenate(([0], np.cumsum(inserted)))
    span = np.ones(n, dtype=np.int64)
    span[:-1] = np.where(fill, step, 1)
    cut = np.flatnonzero(~same | split) + 1
    first = np.concatenate(([0], cut))
    last = np.concatenate((cut, [n])) - 1
    return GapPlan(
        position=position,
        starts=position[first],
        ends=position[last] + 1,
        span=span,
        n_filled=int(inserted.sum()),
        n_splits=int(split.sum()),
    )


@dataclass(frozen=True)
class _Columns:
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    jx: np.ndarray
    jy: np.ndarray
    #: Frames each row stands for (see :class:`GapPlan`); None when no track has a gap.
    span: np.ndarray | None = None


def _kinematics(tracks: Tracks, window_s: float, max_gap_s: float = DEFAULT_MAX_GAP_S) -> _Columns:
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    window = savgol_window(window_s, tracks.fps)
    x = d["x"].to_numpy()
    y = d["y"].to_numpy()
    plan = gap_plan(vid, d["frame"].to_numpy(), max_gap_frames=int(max_gap_s * tracks.fps + 1e-9))
    if plan is None:  # the common case: every track is complete
        starts, ends = track_bounds(vid)

        def der(v: np.ndarray, k: int) -> np.ndarray:
            return derivatives(v, starts, ends, window=window, fps=tracks.fps, deriv=k)

        return _Columns(der(x, 1), der(y, 1), der(x, 2), der(y, 2), der(x, 3), der(y, 3))

    xf, yf = plan.fill(x), plan.fill(y)

    def der_filled(v: np.ndarray, k: int) -> np.ndarray:
        out = derivatives(v, plan.starts, plan.ends, window=window, fps=tracks.fps, deriv=k)
        return out[plan.position]

    return _Columns(
        der_filled(xf, 1),
        der_filled(yf, 1),
        der_filled(xf, 2),
        der_filled(yf, 2),
        der_filled(xf, 3),
        der_filled(yf, 3),
        span=plan.span,
    )


def smoothed_kinematics(
    tracks: Tracks, *, window_s: float = 1.5, max_gap_s: float = DEFAULT_MAX_GAP_S
) -> pd.DataFrame:
    """Velocity, acceleration and jerk of every row, from Savitzky–Golay derivatives.

    Parameters
    ----------
    tracks : Tracks
        Canonical tracks.
    window_s : float, default 1.5
        Smoothing window [s].
    max_gap_s : float, default 0.5
        Longest gap filled for the filter; longer ones split the track (module docstring) [s].

    Returns
    -------
    DataFrame aligned with ``tracks.data`` rows
        ``vx, vy`` [m/s], ``ax, ay`` [m/s²], ``jx, jy`` [m/s³] (``x`` along the road, ``y``
        lateral), ``speed`` [m/s] and ``heading`` [rad, 0 = along +x, positive towards +y].
    """
    k = _kinematics(tracks, window_s, max_gap_s)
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
