"""Framing of a clip: the study's scale and the pixel the target is pinned to.

Legibility is the point. A participant rates a driver from how the red car moves, so the car
must be big and a small sideways move must be visible: at the default 960×540 the target is
at least 60 px long and a 0.5 m lateral move at least 8 px (16 px/m). The road fills most of
the frame height instead of leaving it to verge, and the target sits a third of the way in
from the left, so twice as much road is shown ahead of it (where the gap it keeps is) as behind.

* :func:`study_px_per_m` — one scale for every clip of a study, chosen from the widest road:
  the road with its shoulders fills ``ROAD_FILL`` of the frame height, bounded to
  ``[MIN_PX_PER_M, MAX_PX_PER_M]`` and rounded down to half a pixel per metre.
* :func:`target_anchor` — per clip, the pixel the target is drawn at in every frame (the
  camera has a fixed transform to the target, paper §IV). Horizontally a third of the width;
  vertically the row that centres the road in the frame when the target is at its mean
  lateral position over the clip, so a car in the leftmost lane is not drawn with half the
  frame of verge above it. Within a clip the target never moves on screen; weaving and lane
  changes move the road around it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from analysis.errors import InputError
from renderer.road import RoadSection

__all__ = [
    "MAX_PX_PER_M",
    "MIN_PX_PER_M",
    "ROAD_FILL",
    "TARGET_COLUMN",
    "study_px_per_m",
    "target_anchor",
]

#: Smallest automatic scale [px/m]: a 0.5 m lateral move is then 8 px.
MIN_PX_PER_M = 16.0
#: Largest automatic scale [px/m]: a narrow road does not zoom in so far that less than
#: 40 m of road fits across 960 px.
MAX_PX_PER_M = 24.0
#: Share of the frame height the widest road of the study (with its shoulders) fills [-].
#: Not 1: a lane change moves the road by a lane width around the pinned target.
ROAD_FILL = 0.8
#: Target column as a share of the frame width [-]: one third behind it, two thirds ahead.
TARGET_COLUMN = 1 / 3


def study_px_per_m(roads: Sequence[RoadSection], height: int, *, verge_m: float) -> float:
    """The one scale of a study [px/m], from the widest of its roads.

    Parameters
    ----------
    roads : sequence of RoadSection
        Every site the study's clips come from.
    height : int
        Frame height [px].
    verge_m : float
        Paved shoulder drawn outside each road edge [m] (``Style.verge_m``).
    """
    if not roads:
        raise InputError("`roads` must name at least one road")
    widest = max(r.width for r in roads) + 2 * verge_m
    fit = ROAD_FILL * height / widest
    scale = min(MAX_PX_PER_M, max(MIN_PX_PER_M, fit))
    return math.floor(scale * 2) / 2


def target_anchor(
    road: RoadSection,
    target_cy: np.ndarray,
    *,
    width: int,
    height: int,
    px_per_m: float,
    target_width_m: float,
) -> tuple[float, float]:
    """Pixel ``(u, v)`` the target's centre is drawn at in every frame of one clip.

    Parameters
    ----------
    road : RoadSection
    target_cy : ndarray
        The target's lateral centre over the clip's track frames [m].
    width, height : int
        Frame size [px].
    px_per_m : float
        Scale [px/m].
    target_width_m : float
        The target's width [m]; the row is kept far enough from the frame's top and bottom
        for the whole car to show (a road wider than the frame).
    """
    u = (width - 1) * TARGET_COLUMN
    mean_y = float(np.nanmean(target_cy))
    # Road centre (y = road.width / 2) at the frame's middle row when the target is at mean_y.
    v = (height - 1) / 2 - (road.width / 2 - mean_y) * px_per_m
    margin = target_width_m * px_per_m + 2
    v = min(max(v, margin), height - 1 - margin)
    # Quarter pixels: a stable, exact number for the manifest and the tests.
    return round(u * 4) / 4, round(v * 4) / 4
