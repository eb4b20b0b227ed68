"""The one road and vehicle vocabulary every layer shares (numpy only: cheap to import).

Road frame (docs/road.md; DESIGN §3): ``x`` [m] along the direction of travel, ``y`` [m] from
the road's LEFT edge (so ``+y`` is to the driver's right), lanes numbered 1 = leftmost, lane
``k`` spanning ``y`` in ``[(k - 1) w, k w)`` for lane width ``w``.

* :class:`Road` — lanes and lane width, with the three rules written once: :meth:`Road.lane_centre`,
  :meth:`Road.lane_of` and :meth:`Road.relative_place` (ahead / behind / beside). The planner's
  road (speed limit, route lane), the renderer's drawn section (its ``x`` bounds), the SUMO
  placement of a section and the simulated freeway layout all extend it.
* The defaults: :data:`DEFAULT_LANE_WIDTH`, :data:`DEFAULT_VEHICLE_LENGTH`,
  :data:`DEFAULT_VEHICLE_WIDTH`, :data:`DEFAULT_BESIDE_BAND`.
* The position convention: the canonical track table gives ``x`` at the *front bumper*, the
  planner works with vehicle *centres*. :func:`front_to_centre` and :func:`centre_to_front` are
  the one place that converts.

Names follow one rule (docs/road.md, "Names"): the road and vehicle vocabulary is spelled as
in the canonical table and the DESIGN §10 payloads — ``lanes`` (a count), ``lane_width``,
``length``, ``width``, ``x``, ``y`` — with no unit suffix; everything else that carries a unit
and is not such a name ends in it (``length_m``, ``horizon_s``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.errors import InputError

__all__ = [
    "DEFAULT_BESIDE_BAND",
    "DEFAULT_LANE_WIDTH",
    "DEFAULT_VEHICLE_LENGTH",
    "DEFAULT_VEHICLE_WIDTH",
    "PLACE_AHEAD",
    "PLACE_BEHIND",
    "PLACE_BESIDE",
    "Road",
    "centre_to_front",
    "front_to_centre",
]

#: Lane width [m] wherever a source or a caller gives none: a US freeway lane, 12 ft = 3.66 m,
#: rounded (the I-80 and US-101 NGSIM sites; DESIGN §10's example payload).
DEFAULT_LANE_WIDTH = 3.7
#: Vehicle size [m] wherever a source or a caller gives none: a mid-size passenger car. The
#: simulated traffic's SUMO vehicle types and the planner already used 4.8 × 1.9 m, so a planner
#: scene, the simulation it came from and the clip of it agree (docs/road.md, "Defaults").
DEFAULT_VEHICLE_LENGTH = 4.8
DEFAULT_VEHICLE_WIDTH = 1.9
#: [m] a neighbour at least half a lane over is *beside* within this distance along the road:
#: a car length plus a metre either way, so a car overlapping the ego's length is beside.
DEFAULT_BESIDE_BAND = 6.0

#: Codes of :meth:`Road.relative_place`: the neighbour is ahead (the ego *follows* it: the
#: ``following`` attention), behind (the ego *precedes* it: ``preceding``) or beside
#: (``adjacent``). They index the columns of the planner's place weights.
PLACE_AHEAD, PLACE_BEHIND, PLACE_BESIDE = 0, 1, 2


@dataclass(frozen=True)
class Road:
    """A straight multi-lane road in the road frame.

    Attributes
    ----------
    lanes : int
        Number of lanes, 1 (leftmost, ``y`` in ``[0, lane_width)``) to ``lanes``.
    lane_width : float
        Width of every lane [m].

    Raises
    ------
    InputError
        If ``lanes < 1`` or ``lane_width`` is not a positive finite number [m].
    """

    lanes: int
    lane_width: float = DEFAULT_LANE_WIDTH

    def __post_init__(self) -> None:
        if isinstance(self.lanes, bool) or int(self.lanes) != self.lanes or self.lanes < 1:
            raise InputError(f"`lanes` must be an integer >= 1; got {self.lanes!r}")
        if not (np.isfinite(self.lane_width) and self.lane_width > 0):
            raise InputError(f"`lane_width` must be > 0 [m]; got {self.lane_width!r}")

    @property
    def width(self) -> float:
        """Full road width between the two edges [m]."""
        return self.lanes * self.lane_width

    @property
    def lane_lines(self) -> np.ndarray:
        """Lateral position of the lines between lanes, shape (lanes - 1,) [m]."""
        return np.arange(1, self.lanes) * self.lane_width

    @property
    def edges(self) -> np.ndarray:
        """Lateral position of the left and right road edges, shape (2,) [m]."""
        return np.array([0.0, self.width])

    def lane_centre(self, lane: np.ndarray | int) -> np.ndarray:
        """Lateral position [m] of the centre of ``lane`` (1 = leftmost): ``(lane - ½)·w``.

        Not clipped to ``1..lanes``: a ramp lane ``lanes + 1`` lies one lane beyond the right
        edge, where callers that draw or simulate it want it.
        """
        return (np.asarray(lane, dtype=np.float64) - 0.5) * self.lane_width

    def lane_of(self, y: np.ndarray | float) -> np.ndarray:
        """Lane (1 = leftmost) holding lateral position ``y`` [m]: ``⌊y / w⌋ + 1`` clipped to
        ``1..lanes`` (a point on a lane line belongs to the lane on its right; off the road,
        to the nearest edge lane)."""
        y = np.asarray(y, dtype=np.float64)
        return np.clip(np.floor(y / self.lane_width).astype(np.int64) + 1, 1, self.lanes)

    def relative_place(
        self,
        dx: np.ndarray | float,
        dy: np.ndarray | float,
        *,
        beside_band: float = DEFAULT_BESIDE_BAND,
    ) -> np.ndarray:
        """:data:`PLACE_AHEAD`, :data:`PLACE_BEHIND` or :data:`PLACE_BESIDE` of each neighbour.

        ``dx, dy`` = neighbour minus ego [m], centre to centre. *Beside* = at least half a lane
        over (``|dy| ≥ w/2``) and within ``±beside_band`` along the road (``|dx| ≤ band``, both
        boundaries included); otherwise *ahead* when ``dx > 0`` and *behind* when ``dx ≤ 0``.
        The planner's cost kernel, its cost field and the episode clip's heat map all use this.
        """
        dx = np.asarray(dx)
        beside = (np.abs(dy) >= 0.5 * self.lane_width) & (np.abs(dx) <= beside_band)
        return np.where(beside, PLACE_BESIDE, np.where(dx > 0, PLACE_AHEAD, PLACE_BEHIND))


def front_to_centre(
    x: np.ndarray | float,
    y: np.ndarray | float,
    length: np.ndarray | float,
    heading: np.ndarray | float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle centre from its front-bumper point: half a length back along the heading.

    Parameters
    ----------
    x, y : ndarray or float
        Front-bumper point [m] (the canonical table's ``x``; any Cartesian frame).
    length : ndarray or float
        Vehicle length [m].
    heading : ndarray or float
        [rad] from the frame's ``+x`` towards its ``+y`` (in the road frame: positive = to the
        right). 0, the default, moves along ``x`` only.

    Returns
    -------
    (cx, cy) : ndarray
        The centre [m]; :func:`centre_to_front` inverts it exactly.
    """
    half = 0.5 * np.asarray(length, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if np.ndim(heading) == 0 and heading == 0:  # the common case, without trigonometry
        return x - half, y + 0.0 * half
    h = np.asarray(heading, dtype=np.float64)
    return x - half * np.cos(h), y - half * np.sin(h)


def centre_to_front(
    cx: np.ndarray | float,
    cy: np.ndarray | float,
    length: np.ndarray | float,
    heading: np.ndarray | float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Front-bumper point from the vehicle centre: the inverse of :func:`front_to_centre`."""
    half = 0.5 * np.asarray(length, dtype=np.float64)
    cx = np.asarray(cx, dtype=np.float64)
    cy = np.asarray(cy, dtype=np.float64)
    if np.ndim(heading) == 0 and heading == 0:
        return cx + half, cy + 0.0 * half
    h = np.asarray(heading, dtype=np.float64)
    return cx + half * np.cos(h), cy + half * np.sin(h)
