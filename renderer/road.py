"""The road a clip is drawn on: an :class:`analysis.road.Road` (lanes, lane width) extended with
the recorded section's extent, :class:`RoadSection`.

Trajectory files describe vehicles, not the road, so the geometry is inferred from the tracks:

* lanes ``1..lanes`` are the lanes holding at least ``min_lane_share`` of all rows (NGSIM I-80
  camera 6 has a stray lane 9 with 0.2 % of rows; it is not a mainline lane);
* the lane width is the median spacing of the per-lane median ``y`` (DESIGN §4 uses the same
  per-lane median as lane centre), or ``default_lane_width``
  (:data:`analysis.road.DEFAULT_LANE_WIDTH`) when the source has no lateral data;
* the **visible section** ``[x_start, x_end]`` is where the recording is complete, so that a
  vehicle entering or leaving the recorded section appears and vanishes at its edge, never in
  the middle of the screen. See :func:`visible_section` for the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.features import lane_centres as observed_lane_centres
from analysis.road import (
    DEFAULT_LANE_WIDTH,
    DEFAULT_VEHICLE_LENGTH,
    DEFAULT_VEHICLE_WIDTH,
    Road,
)
from analysis.tracks import Tracks

__all__ = [
    "RoadSection",
    "display_sizes",
    "lane_centres",
    "road_from_tracks",
    "visible_section",
]


@dataclass(frozen=True)
class RoadSection(Road):
    """A :class:`analysis.road.Road` with the along-road extent of its visible section.

    Parameters
    ----------
    lanes, lane_width
        As :class:`analysis.road.Road` (lanes 1 = leftmost; [m]); its ``width``,
        ``lane_lines`` and ``edges`` are what the painter draws.
    x_start, x_end : float
        Along-road extent of the visible (recorded) section [m]; ``-inf``/``inf`` for an
        unbounded road (a simulation that knows every vehicle everywhere).
    """

    x_start: float = -math.inf
    x_end: float = math.inf

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.x_end > self.x_start:
            raise InputError(f"`x_end` must be > `x_start` [m]; got {self.x_start} .. {self.x_end}")


def lane_centres(road: Road, lane: np.ndarray) -> np.ndarray:
    """Lateral centre of each lane number as drawn [m]; lanes beyond the mainline sit one lane
    outside.

    A lane number above ``road.lanes`` (a ramp or an undocumented lane) is drawn just outside
    the right edge rather than several lanes away, because without lateral data its true
    position is unknown and far away would look like a second road.
    """
    return road.lane_centre(np.clip(np.asarray(lane, dtype=np.float64), 1, road.lanes + 1))


def display_sizes(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """Length and width of every row as drawn [m]: the recorded size, where it is 0 the
    default passenger car (:data:`analysis.road.DEFAULT_VEHICLE_LENGTH` × ``_WIDTH``)."""
    length = tracks.data["length"].to_numpy(dtype=np.float64)
    width = tracks.data["width"].to_numpy(dtype=np.float64)
    length = np.where(length > 0, length, DEFAULT_VEHICLE_LENGTH)
    width = np.where(width > 0, width, DEFAULT_VEHICLE_WIDTH)
    return length, width


def visible_section(tracks: Tracks, *, quantile: float = 0.95) -> tuple[float, float]:
    """The along-road extent ``[x_start, x_end]`` [m] in which every vehicle is drawn.

    The rule: a vehicle that *enters* the recording (its first frame is after the recording's
    first frame) must be beyond ``x_start`` only after its first sample, and a vehicle that
    *leaves* (last frame before the recording's last frame) must have its rear bumper beyond
    ``x_end`` at its last sample. Then drawing only ``[x_start, x_end]`` makes vehicles slide in
    and out across the edges. So ``x_start`` is the ``quantile`` of the entering vehicles' first
    front-bumper positions and ``x_end`` the ``1 - quantile`` of the leaving vehicles' last
    rear-bumper positions. A quantile rather than the extreme keeps a few late-starting track
    fragments from shrinking the section; those few still appear inside it (documented).

    Vehicles present in the recording's first frame, or still present in its last, are not
    entering or leaving; they are simply there when a clip starts or ends.
    """
    df = tracks.data
    length, _ = display_sizes(tracks)
    group = df.groupby("vehicle_id", sort=False)
    first = group.head(1)
    last = group.tail(1)
    f_min, f_max = int(df["frame"].min()), int(df["frame"].max())
    entering = first.loc[first["frame"] > f_min, "x"].to_numpy()
    rear_last = last["x"].to_numpy() - length[last.index.to_numpy()]
    leaving = rear_last[last["frame"].to_numpy() < f_max]
    x_lo = float(np.quantile(entering, quantile)) if len(entering) else float(df["x"].min())
    x_hi = float(np.quantile(leaving, 1 - quantile)) if len(leaving) else float(df["x"].max())
    if not x_hi > x_lo:
        # A degenerate recording (every vehicle enters late and leaves early in a short
        # window): fall back to the full extent rather than an empty section.
        x_lo, x_hi = float(df["x"].min() - length.max()), float(df["x"].max())
    return x_lo, x_hi


def road_from_tracks(
    tracks: Tracks,
    *,
    min_lane_share: float = 0.01,
    default_lane_width: float = DEFAULT_LANE_WIDTH,
    section_quantile: float = 0.95,
) -> RoadSection:
    """Infer the road a set of tracks drives on (see the module docstring for the rules).

    Parameters
    ----------
    tracks : Tracks
        One site.
    min_lane_share : float
        Lanes holding a smaller share of all rows are not mainline lanes.
    default_lane_width : float
        Lane width when the source has no lateral data [m].
    section_quantile : float
        See :func:`visible_section`.
    """
    lane = tracks.data["lane"].to_numpy()
    counts = pd.Series(lane).value_counts()
    main = counts[(counts / len(lane) >= min_lane_share) & (counts.index >= 1)]
    lanes = int(main.index.max()) if len(main) else 1
    lane_width = default_lane_width
    if tracks.has_lateral:
        centre = observed_lane_centres(tracks)
        centre = centre[(centre.index >= 1) & (centre.index <= lanes)]
        if len(centre) >= 2:
            spacing = np.diff(centre.to_numpy()) / np.diff(centre.index.to_numpy())
            lane_width = float(np.median(spacing))
        elif len(centre) == 1:
            # One lane: its centre is half a lane from the left edge.
            lane_width = float(2 * centre.iloc[0] / (2 * centre.index[0] - 1))
        if not lane_width > 0:
            lane_width = default_lane_width
    x_start, x_end = visible_section(tracks, quantile=section_quantile)
    return RoadSection(lanes=lanes, lane_width=lane_width, x_start=x_start, x_end=x_end)
