"""SUMO coordinates <-> the canonical road frame (DESIGN §3) for a straight road section:
:class:`SumoRoad`, an :class:`analysis.road.Road` placed in SUMO's network coordinates.

SUMO gives a vehicle's position as the centre of its *front bumper* in network coordinates
``(X, Y)`` [m] and its heading as a navigational angle ``a`` [deg] (0 = north = +Y, 90 = east =
+X, clockwise). The road frame has ``x`` along travel (front bumper), ``y`` from the road's LEFT
edge to the vehicle *centre*, and lane 1 = leftmost, while SUMO numbers lanes from the right
(index 0 = rightmost).

With the travel direction ``u = (sin θ, cos θ)`` of the section (θ its SUMO angle), the left
normal ``n = (-u_Y, u_X)`` and ``O`` the point on the road's left edge at the section start:

- ``x = (P_front - O) · u``
- ``P_centre = P_front - (length / 2) (sin a, cos a)`` (:func:`analysis.road.front_to_centre`
  with the heading ``π/2 - a`` of the SUMO frame)
- ``y = -(P_centre - O) · n``  (distance to the right of the left edge)
- ``lane = floor(y / lane_width) + 1``, clipped to ``1..lanes`` (:meth:`analysis.road.Road.lane_of`)
  — the lane holding the vehicle's
  centre, the same rule SUMO's sublane model uses; it numbers lanes from the left on every edge
  (an auxiliary lane on the right becomes lane ``lanes``), and needs no lane ids, so internal
  junction lanes need no special case.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.road import Road, centre_to_front, front_to_centre

__all__ = ["SumoRoad", "road_to_sumo", "same_lane_neighbours", "sumo_to_road"]


@dataclass(frozen=True, kw_only=True)
class SumoRoad(Road):
    """A :class:`analysis.road.Road` (the straight recorded section) placed in SUMO's network
    coordinates.

    Attributes
    ----------
    lanes, lane_width
        As :class:`analysis.road.Road`; ``lanes`` counts an auxiliary (on-ramp) lane.
    origin_x, origin_y : float
        SUMO coordinates of the road's left edge at the section start [m].
    angle_deg : float
        SUMO navigational angle of the direction of travel [deg] (90 = +X).
    length_m : float
        Length of the recorded section [m].
    """

    origin_x: float
    origin_y: float
    angle_deg: float
    length_m: float

    @property
    def direction(self) -> np.ndarray:
        """Unit vector of travel in SUMO coordinates."""
        a = math.radians(self.angle_deg)
        # rounded so that axis-aligned roads are exact (cos 90° is 6e-17, not 0): a car on
        # the section start line then has x = 0.0, not -1e-15
        return np.round(np.array([math.sin(a), math.cos(a)]), 15)

    @property
    def left_normal(self) -> np.ndarray:
        """Unit vector pointing to the left of travel in SUMO coordinates."""
        u = self.direction
        return np.array([-u[1], u[0]])

    @classmethod
    def from_net(cls, net_path: str | Path, *, edges: tuple[str, ...] = ("section",)) -> SumoRoad:
        """Read the geometry from a SUMO ``.net.xml``: the named edges form the straight section.

        The first edge's leftmost lane gives the origin and direction; the widest edge gives the
        number of lanes; the section length is the sum of the edges' lengths.

        Raises
        ------
        InputError
            If an edge is missing from the file, naming the edge and the file.
        """
        root = ET.parse(net_path).getroot()
        found = {e.get("id"): e for e in root.iter("edge") if e.get("id") in edges}
        for name in edges:
            if name not in found:
                raise InputError(f"{net_path}: edge {name!r} not found; expected edges {edges}")
        first = sorted(found[edges[0]].iter("lane"), key=lambda ln: int(ln.get("index", "0")))
        left = first[-1]
        width = float(left.get("width", "3.2"))
        pts = np.array(
            [[float(v) for v in p.split(",")[:2]] for p in left.get("shape", "").split()]
        )
        d = pts[-1] - pts[0]
        u = d / np.hypot(*d)
        n = np.array([-u[1], u[0]])
        origin = pts[0] + n * width / 2.0
        lanes = max(len(list(found[e].iter("lane"))) for e in edges)
        length = sum(float(next(found[e].iter("lane")).get("length", "0")) for e in edges)
        return cls(
            origin_x=float(origin[0]),
            origin_y=float(origin[1]),
            angle_deg=float(math.degrees(math.atan2(u[0], u[1]))),
            lane_width=width,
            lanes=lanes,
            length_m=length,
        )


def sumo_to_road(
    x: np.ndarray,
    y: np.ndarray,
    angle_deg: np.ndarray,
    length: np.ndarray | float,
    geometry: SumoRoad,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convert SUMO front-bumper positions to road-frame ``(x, y, lane)``.

    Parameters
    ----------
    x, y : ndarray of shape (n,)
        SUMO front-bumper centre [m].
    angle_deg : ndarray of shape (n,)
        SUMO navigational heading of each vehicle [deg].
    length : ndarray of shape (n,) or float
        Vehicle length [m] (to move from the front bumper to the centre laterally).
    geometry : SumoRoad

    Returns
    -------
    x_road : ndarray [m], front bumper along travel from the section start
    y_road : ndarray [m], vehicle centre from the left edge
    lane : ndarray of int64, 1 = leftmost
    """
    u, n = geometry.direction, geometry.left_normal
    px = np.asarray(x, dtype=float) - geometry.origin_x
    py = np.asarray(y, dtype=float) - geometry.origin_y
    # SUMO's navigational angle a is the mathematical heading π/2 - a of the (X, Y) frame
    heading = np.radians(90.0 - np.asarray(angle_deg, dtype=float))
    cx, cy = front_to_centre(px, py, length, heading)
    x_road = px * u[0] + py * u[1]
    y_road = -(cx * n[0] + cy * n[1])
    lane = geometry.lane_of(y_road)
    return x_road, y_road, lane


def road_to_sumo(
    x: np.ndarray,
    y: np.ndarray,
    heading_rad: np.ndarray | float,
    length: np.ndarray | float,
    geometry: SumoRoad,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`sumo_to_road`: road ``(x, y, heading)`` to SUMO ``(X, Y, angle)``.

    Parameters
    ----------
    x : ndarray [m], front bumper along travel; y : ndarray [m], centre from the left edge.
    heading_rad : ndarray or float
        Heading in the road frame [rad], 0 = along travel, positive = turning LEFT
        (towards smaller ``y``).
    length : ndarray or float
        Vehicle length [m].
    geometry : SumoRoad

    Returns
    -------
    X, Y : ndarray [m], SUMO front-bumper centre (what ``vehicle.moveToXY`` takes)
    angle : ndarray [deg], SUMO navigational angle
    """
    u, n = geometry.direction, geometry.left_normal
    h = np.asarray(heading_rad, dtype=float)
    # heading vector in SUMO coordinates: cos h along u, sin h to the left
    hx = np.cos(h) * u[0] + np.sin(h) * n[0]
    hy = np.cos(h) * u[1] + np.sin(h) * n[1]
    # the centre along travel (the front bumper's x is half a length ahead of it along the
    # heading); the centre is -y along the left normal
    along, _ = front_to_centre(x, 0.0, length, h)
    cx = geometry.origin_x + along * u[0] - np.asarray(y, dtype=float) * n[0]
    cy = geometry.origin_y + along * u[1] - np.asarray(y, dtype=float) * n[1]
    fx, fy = centre_to_front(cx, cy, length, np.arctan2(hy, hx))
    angle = np.degrees(np.arctan2(hx, hy)) % 360.0
    return fx, fy, angle


def same_lane_neighbours(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Preceding / following vehicle ids: the nearest ahead / behind in the same lane and frame.

    Parameters
    ----------
    df : DataFrame
        With ``vehicle_id``, ``frame``, ``lane`` and ``x`` [m].

    Returns
    -------
    preceding, following : ndarray of int64 aligned with ``df`` rows (0 = none)
    """
    order = np.lexsort((df["x"].to_numpy(), df["lane"].to_numpy(), df["frame"].to_numpy()))
    fr = df["frame"].to_numpy()[order]
    ln = df["lane"].to_numpy()[order]
    vid = df["vehicle_id"].to_numpy()[order]
    same_next = np.zeros(len(order), dtype=bool)
    same_next[:-1] = (fr[1:] == fr[:-1]) & (ln[1:] == ln[:-1])
    ahead = np.zeros(len(order), dtype=np.int64)
    ahead[:-1] = np.where(same_next[:-1], vid[1:], 0)
    behind = np.zeros(len(order), dtype=np.int64)
    behind[1:] = np.where(same_next[:-1], vid[:-1], 0)
    preceding = np.empty_like(ahead)
    following = np.empty_like(behind)
    preceding[order] = ahead
    following[order] = behind
    return preceding, following
