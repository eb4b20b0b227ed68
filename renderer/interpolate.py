"""Resample vehicle poses from the track rate (NGSIM 10 Hz) to the video rate (30 fps).

Output frame ``k`` of a clip starting at track frame ``f0`` shows time ``(f0 + k r) / fps_in``
with ``r = fps_in / fps_out``. Poses are linearly interpolated between the two recorded samples
around that time. The rule for appearing and vanishing: **a vehicle is drawn at an output time
only if it is recorded at both samples around it** (or exactly at it), i.e. only within its
recorded time span. Nothing is extrapolated. Together with the section clipping in
:mod:`renderer.draw` (nothing drawn outside the recorded section's ``x`` extent, see
:func:`renderer.road.visible_section`), vehicles enter and leave at the section's edges.

Everything is computed at once for all vehicles and all output frames of a clip, on a dense
(vehicle × track frame) grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.errors import InputError

__all__ = ["Motion", "interpolate_motion", "output_track_frames"]


@dataclass(frozen=True)
class Motion:
    """Poses of every vehicle at every output frame.

    Attributes
    ----------
    vehicle_id : ndarray of shape (n_vehicles,)
    cx, cy : ndarray of shape (n_out, n_vehicles)
        Rectangle centre [m]; NaN where the vehicle is not drawn.
    heading : ndarray of shape (n_out, n_vehicles)
        [rad]; NaN where the vehicle is not drawn.
    visible : ndarray of shape (n_out, n_vehicles), bool
        Recorded at this output time (see the module docstring).
    length, width : ndarray of shape (n_vehicles,)
        Size [m] (the vehicle's median over its rows).
    """

    vehicle_id: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    heading: np.ndarray
    visible: np.ndarray
    length: np.ndarray
    width: np.ndarray

    def index_of(self, vehicle_id: int) -> int:
        """Column of ``vehicle_id``; raises KeyError when the clip does not contain it."""
        hits = np.flatnonzero(self.vehicle_id == vehicle_id)
        if len(hits) == 0:
            raise KeyError(f"vehicle {vehicle_id} is not in this clip")
        return int(hits[0])


def output_track_frames(start_frame: int, n_out: int, fps_in: float, fps_out: float) -> np.ndarray:
    """Fractional track frame shown at each output frame, shape (n_out,)."""
    return start_frame + np.arange(n_out) * (fps_in / fps_out)


def interpolate_motion(
    vehicle_id: np.ndarray,
    frame: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    heading: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    *,
    start_frame: int,
    n_out: int,
    fps_in: float,
    fps_out: float,
) -> Motion:
    """Poses at ``n_out`` output frames from recorded rows (any order, any vehicles).

    Parameters
    ----------
    vehicle_id, frame : ndarray of shape (n_rows,), int
        The rows' vehicle and track frame; (vehicle_id, frame) unique.
    cx, cy : ndarray of shape (n_rows,)
        Rectangle centre [m].
    heading : ndarray of shape (n_rows,)
        [rad]; interpolated along the shorter arc.
    length, width : ndarray of shape (n_rows,)
        [m].
    start_frame : int
        Track frame shown by output frame 0.
    n_out : int
        Number of output frames.
    fps_in, fps_out : float
        Track rate and video rate [Hz].
    """
    if n_out < 1:
        raise InputError(f"`n_out` must be >= 1; got {n_out}")
    t = output_track_frames(start_frame, n_out, fps_in, fps_out)
    # Guard the floor against k * (1/3) landing a hair below an integer.
    i0 = np.floor(t - start_frame + 1e-9).astype(np.int64)
    a = np.clip(t - start_frame - i0, 0.0, None)
    a[a < 1e-9] = 0.0
    n_grid = int(i0[-1]) + 2

    row = np.asarray(frame, dtype=np.int64) - start_frame
    keep = (row >= 0) & (row < n_grid)
    row = row[keep]
    ids, col = np.unique(np.asarray(vehicle_id)[keep], return_inverse=True)
    n_veh = len(ids)

    def grid(values: np.ndarray) -> np.ndarray:
        g = np.full((n_grid, n_veh), np.nan)
        g[row, col] = np.asarray(values, dtype=np.float64)[keep]
        return g

    gx, gy, gh = grid(cx), grid(cy), grid(heading)
    present = np.zeros((n_grid, n_veh), bool)
    present[row, col] = True
    out_x, out_y, out_h, visible = _resample(gx, gy, gh, present, i0, a)
    if n_veh == 0:
        sizes = np.full((2, n_veh), np.nan)
        return Motion(ids, out_x, out_y, out_h, visible, sizes[0], sizes[1])
    kept_length = np.asarray(length, dtype=np.float64)[keep]
    kept_width = np.asarray(width, dtype=np.float64)[keep]
    return Motion(
        vehicle_id=ids,
        cx=out_x,
        cy=out_y,
        heading=out_h,
        visible=visible,
        length=_median_per_vehicle(kept_length, col, n_veh),
        width=_median_per_vehicle(kept_width, col, n_veh),
    )


def _resample(
    gx: np.ndarray,
    gy: np.ndarray,
    gh: np.ndarray,
    present: np.ndarray,
    i0: np.ndarray,
    a: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centre, heading (along the shorter arc) and visibility at each output frame, from the
    (track frame × vehicle) grids: output frame k lies ``a[k]`` of the way from grid row
    ``i0[k]`` to the next."""
    a2 = a[:, None]
    visible = present[i0] & ((a2 == 0) | present[i0 + 1])
    # Where a == 0 the next sample may be missing (NaN): weight it out explicitly.
    nxt = np.where(a2 > 0, 1.0, 0.0)

    def lerp(g: np.ndarray) -> np.ndarray:
        g1 = np.where(nxt > 0, g[i0 + 1], 0.0)
        return g[i0] * (1 - a2) + g1 * a2

    out_x, out_y = lerp(gx), lerp(gy)
    dh = np.where(nxt > 0, gh[i0 + 1] - gh[i0], 0.0)
    dh = (dh + np.pi) % (2 * np.pi) - np.pi
    out_h = gh[i0] + a2 * dh
    for arr in (out_x, out_y, out_h):
        arr[~visible] = np.nan
    return out_x, out_y, out_h, visible


def _median_per_vehicle(values: np.ndarray, col: np.ndarray, n_veh: int) -> np.ndarray:
    """The median of ``values`` over each vehicle's rows (``col``: its column), shape (n_veh,)."""
    out = np.full(n_veh, np.nan)
    order = np.argsort(col, kind="stable")
    bounds = np.flatnonzero(np.r_[True, np.diff(col[order]) != 0, True])
    v = values[order]
    # One median per vehicle: a short loop over the clip's vehicles (tens), not frames.
    out[col[order][bounds[:-1]]] = [
        np.median(v[s:e]) for s, e in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    return out
