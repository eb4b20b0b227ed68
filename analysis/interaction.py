"""2-D interaction measures per row: time to contact, approach time and required deceleration.

Lane-based measures see only the same-lane leader: a car closing on one in the next lane whose
outline overlaps its own laterally, or a car cutting in, has no TTC until the lane ids agree.
These measures look at every other vehicle of the frame in the plane, with outlines as the
road-frame rectangles of :mod:`analysis.geometry` (the planner's collision geometry), under
constant velocity from the current (smoothed) velocities:

* **2-D TTC** (Hou, List & Guo 2014, Comput. Intell. Neurosci. 761047): the first time the two
  outlines overlap (:func:`analysis.geometry.contact_time`), 0 when they overlap now, capped at
  ``cap`` (also when they never meet); the row's value is the smallest over the others;
* **ACT**, the anticipated collision time (Venthuruthiyil & Chunchu 2022, Transp. Res. C 139):
  ``δ / (−dδ/dt)`` on the shortest distance δ between the outlines, ``hypot(g_x, g_y)`` with the
  gaps beyond the half-size sums; its rate is exact for the rectangles (a gap that is 0 does not
  change). Capped at ``cap`` when not closing, 0 when touching; smallest over the others;
* **DRAC**, the deceleration rate to avoid the crash (Almqvist et al. 1991): the closing speed
  along the axis that decides the contact over twice the 2-D TTC, ``u / (2 t)`` (for a leader,
  ``Δv² / (2 gap)``); 0 without a predicted contact, ``DRAC_CAP_MPS2`` when overlapping now;
  largest over the others.

Frames are laid out as padded (frames × vehicles) arrays and all pairs of a chunk of frames
computed at once, about ``budget`` pair entries per chunk; the Python loop is over chunks. The
default of 65,536 pairs keeps each of the dozen temporaries at 512 kB, in cache: on 150 cars per
frame it ran twice as fast as chunks of a million pairs (``bench/features.py --interaction``).
"""

from __future__ import annotations

import numpy as np

from analysis.geometry import contact_time

__all__ = ["DRAC_CAP_MPS2", "interaction_measures"]

#: DRAC is capped here [m/s²]: twice what a car can brake, so an overlap stays finite.
DRAC_CAP_MPS2 = 20.0


def _chunks(counts: np.ndarray, budget: int) -> list[tuple[int, int, int]]:
    """(first frame, end frame, widest frame) of consecutive frames of about ``budget`` pairs."""
    out = []
    b = 0
    while b < len(counts):
        width = int(counts[b])
        e = b + 1
        while e < len(counts) and (e - b + 1) * max(width, int(counts[e])) ** 2 <= budget:
            width = max(width, int(counts[e]))
            e += 1
        out.append((b, e, width))
        b = e
    return out


def _pairs(
    cols: dict[str, np.ndarray], cap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per slot of (frames, slots) arrays: min 2-D TTC, min ACT, max DRAC, any other car."""

    def rel(name: str) -> np.ndarray:
        v = cols[name]
        return v[:, None, :] - v[:, :, None]  # [f, i, j] = value of j minus value of i

    px, py, ux, uy = rel("x"), rel("y"), rel("vx"), rel("vy")
    rx = cols["half_l"][:, None, :] + cols["half_l"][:, :, None]
    ry = cols["half_w"][:, None, :] + cols["half_w"][:, :, None]
    other = cols["real"][:, None, :] & cols["real"][:, :, None]
    n = px.shape[1]
    other[:, np.arange(n), np.arange(n)] = False
    with np.errstate(invalid="ignore", divide="ignore"):
        t, closing = contact_time(px, py, ux, uy, rx, ry)
        gx = np.maximum(np.abs(px) - rx, 0.0)
        gy = np.maximum(np.abs(py) - ry, 0.0)
        delta = np.hypot(gx, gy)
        rate = (gx * np.sign(px) * ux + gy * np.sign(py) * uy) / delta  # dδ/dt where δ > 0
        act = np.where(delta == 0, 0.0, np.where(rate < 0, delta / -rate, np.inf))
        drac = np.where(t == 0, DRAC_CAP_MPS2, np.where(np.isfinite(t), closing / (2 * t), 0.0))
    t = np.where(other, t, np.inf)
    act = np.where(other, act, np.inf)
    drac = np.where(other, np.minimum(drac, DRAC_CAP_MPS2), -np.inf)
    return (
        np.minimum(t.min(axis=2), cap),
        np.minimum(act.min(axis=2), cap),
        drac.max(axis=2),
        other.any(axis=2),
    )


def interaction_measures(
    frame: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    *,
    cap: float,
    budget: int = 1 << 16,
) -> dict[str, np.ndarray]:
    """Per row: ``ttc2d`` [s], ``act`` [s] (both capped at ``cap``) and ``drac`` [m/s²].

    Parameters
    ----------
    frame : ndarray of int, shape (n,)
    x, y : ndarray of shape (n,)
        Centres in the road frame [m].
    vx, vy : ndarray of shape (n,)
        Velocities [m/s] (NaN is taken as 0).
    length, width : ndarray of shape (n,)
        Outline [m].

    Returns
    -------
    dict of ndarray
        Row order as given; NaN where the row is alone in its frame.
    """
    n = len(x)
    order = np.argsort(frame, kind="stable")
    f_sorted = frame[order]
    first = np.flatnonzero(np.r_[True, f_sorted[1:] != f_sorted[:-1]])
    counts = np.diff(np.r_[first, n])
    slot = np.arange(n) - np.repeat(first, counts)
    frame_idx = np.repeat(np.arange(len(counts)), counts)
    values = {
        "x": x,
        "y": y,
        "vx": np.nan_to_num(vx, nan=0.0),
        "vy": np.nan_to_num(vy, nan=0.0),
        "half_l": length / 2,
        "half_w": width / 2,
    }
    out = {k: np.full(n, np.nan) for k in ("ttc2d", "act", "drac")}
    for b, e, w in _chunks(counts, budget):
        rows = slice(first[b], first[e - 1] + counts[e - 1])
        fi, si, src = frame_idx[rows] - b, slot[rows], order[rows]
        cols = {}
        for name, v in values.items():
            grid = np.zeros((e - b, w))
            grid[fi, si] = v[src]
            cols[name] = grid
        real = np.zeros((e - b, w), dtype=bool)
        real[fi, si] = True
        cols["real"] = real
        ttc, act, drac, has = _pairs(cols, cap)
        alone = ~has[fi, si]
        out["ttc2d"][src] = np.where(alone, np.nan, ttc[fi, si])
        out["act"][src] = np.where(alone, np.nan, act[fi, si])
        out["drac"][src] = np.where(alone, np.nan, drac[fi, si])
    return out
