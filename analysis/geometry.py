"""Vehicle outlines as axis-aligned rectangles of the road frame: overlap and first contact.

One geometry for the planner's collision test (:mod:`analysis.navigation.collision`) and the
2-D interaction features (:mod:`analysis.interaction`). Two outlines overlap when their centres
are closer than the half-length sum along ``x`` *and* the half-width sum along ``y`` (strictly:
touching is not overlapping). Under constant relative velocity each of the two conditions holds
on one open interval of time, so the first contact is where both intervals begin to overlap:
a closed form, evaluated over whole arrays of pairs at once.
"""

from __future__ import annotations

import numpy as np

__all__ = ["boxes_overlap", "contact_time"]


def boxes_overlap(
    dx: np.ndarray, dy: np.ndarray, reach_x: np.ndarray, reach_y: np.ndarray
) -> np.ndarray[tuple[int, ...], np.dtype[np.bool_]]:
    """Whether rectangles whose centres differ by ``(dx, dy)`` overlap (half-size sums
    ``reach_x``, ``reach_y``, margins included by the caller) [m]; broadcasts."""
    return np.asarray((np.abs(dx) < reach_x) & (np.abs(dy) < reach_y), dtype=np.bool_)


def _axis_interval(
    p: np.ndarray, u: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Times ``(lo, hi)`` during which ``|p + u t| < reach``; an empty one has lo ≥ hi."""
    inside = np.abs(p) < reach
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (-reach - p) / u
        b = (reach - p) / u
    still = u == 0
    lo = np.where(still, np.where(inside, -np.inf, np.inf), np.minimum(a, b))
    hi = np.where(still, np.where(inside, np.inf, -np.inf), np.maximum(a, b))
    return lo, hi


def contact_time(
    px: np.ndarray,
    py: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    reach_x: np.ndarray,
    reach_y: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """First time ``t ≥ 0`` at which two outlines overlap under constant velocity [s].

    Parameters
    ----------
    px, py : ndarray
        Centre of the other vehicle minus one's own [m].
    ux, uy : ndarray
        Velocity of the other vehicle minus one's own [m/s].
    reach_x, reach_y : ndarray
        Half-length sum and half-width sum [m].

    Returns
    -------
    (time, closing) : ndarray, ndarray
        ``time`` is 0 when they overlap now and inf when they never will (all broadcast
        together); ``closing`` is the relative speed along the axis whose overlap begins last,
        the one that decides the contact [m/s] (``|ux|`` or ``|uy|``; 0 where no contact).
    """
    lo_x, hi_x = _axis_interval(px, ux, reach_x)
    lo_y, hi_y = _axis_interval(py, uy, reach_y)
    start = np.maximum(np.maximum(lo_x, lo_y), 0.0)
    end = np.minimum(hi_x, hi_y)
    hits = start < end
    time = np.where(hits, start, np.inf)
    closing = np.where(lo_x >= lo_y, np.abs(ux), np.abs(uy))
    return time, np.where(hits, closing, 0.0)
