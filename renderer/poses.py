"""The pose of every recorded row as drawn: rectangle centre, heading and size.

* Heading comes from the smoothed velocity (:func:`analysis.kinematics.smoothed_kinematics`),
  not from differences of raw positions, which jitter (NGSIM).
* The canonical ``x`` is the front bumper; the rectangle centre is half a length behind it
  along the heading (:func:`analysis.road.front_to_centre`).
* Sizes default to a passenger car where the source has none (:func:`renderer.road.display_sizes`).
* Without lateral data (``tracks.has_lateral`` False, e.g. the shared NGSIM camera-6 file) cars
  sit on their lane centre. A lane change would then be a 3.7 m jump between two samples, so
  the displayed lateral position is the lane centre smoothed over ``lane_change_s`` (a moving
  average: a change becomes a ramp of that duration), and the heading follows that ramp. This
  is display only; features never see it (they report lateral features as NaN for such data).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from analysis.kinematics import smoothed_kinematics
from analysis.road import front_to_centre
from analysis.tracks import Tracks
from renderer.road import RoadSection, display_sizes, lane_centres

__all__ = ["POSE_COLUMNS", "row_poses"]

POSE_COLUMNS = ("vehicle_id", "frame", "cx", "cy", "heading", "length", "width")


def row_poses(
    tracks: Tracks,
    road: RoadSection,
    *,
    smooth_window_s: float = 1.5,
    lane_change_s: float = 3.0,
) -> pd.DataFrame:
    """Pose of every row of ``tracks`` as drawn, aligned with ``tracks.data``.

    Parameters
    ----------
    tracks : Tracks
        One site.
    road : RoadSection
        Gives lane centres when the source has no lateral data.
    smooth_window_s : float
        Savitzky-Golay window for the velocity the heading comes from [s].
    lane_change_s : float
        Duration of a displayed lane change when there is no lateral data [s].

    Returns
    -------
    DataFrame with :data:`POSE_COLUMNS`
        ``cx, cy`` [m], ``heading`` [rad], ``length, width`` [m].
    """
    d = tracks.data
    kin = smoothed_kinematics(tracks, window_s=smooth_window_s)
    vx = kin["vx"].to_numpy()
    vid = d["vehicle_id"].to_numpy()
    length, width = display_sizes(tracks)
    if tracks.has_lateral:
        cy = d["y"].to_numpy(dtype=np.float64)
        heading = kin["heading"].to_numpy()
    else:
        centre = pd.Series(lane_centres(road, d["lane"].to_numpy()))
        window = max(1, int(round(lane_change_s * tracks.fps)))
        cy = (
            centre.groupby(vid, sort=False)
            .rolling(window, center=True, min_periods=1)
            .mean()
            .reset_index(level=0, drop=True)
            .sort_index()
            .to_numpy()
        )
        vy = _gradient_within(cy, vid) * tracks.fps
        heading = np.arctan2(vy, np.where(np.isfinite(vx), vx, 0.0))
    # Tracks too short for the filter have NaN velocity: draw them straight along the road.
    heading = np.where(np.isfinite(heading), heading, 0.0)
    cx, cy = front_to_centre(d["x"].to_numpy(dtype=np.float64), cy, length, heading)
    return pd.DataFrame(
        {
            "vehicle_id": vid,
            "frame": d["frame"].to_numpy(),
            "cx": cx,
            "cy": cy,
            "heading": heading,
            "length": length,
            "width": width,
        }
    )


def _gradient_within(values: np.ndarray, group: np.ndarray) -> np.ndarray:
    """``np.gradient`` per contiguous group (central inside, one-sided at both ends) [1/row]."""
    n = len(values)
    out = np.zeros(n)
    if n < 2:
        return out
    same_next = np.r_[group[1:] == group[:-1], False]
    same_prev = np.r_[False, group[1:] == group[:-1]]
    nxt = np.where(same_next, np.r_[values[1:], 0.0], values)
    prv = np.where(same_prev, np.r_[0.0, values[:-1]], values)
    span = same_next.astype(float) + same_prev.astype(float)
    np.divide(nxt - prv, span, out=out, where=span > 0)
    return out
