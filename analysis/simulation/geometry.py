"""SUMO coordinates <-> the canonical road frame (DESIGN §3) for a straight road section.

SUMO gives a vehicle's position as the centre of its *front bumper* in network coordinates
``(X, Y)`` [m] and its heading as a navigational angle ``a`` [deg] (0 = north = +Y, 90 = east =
+X, clockwise). The road frame has ``x`` along travel (front bumper), ``y`` from the road's LEFT
edge to the vehicle *centre*, and lane 1 = leftmost, while SUMO numbers lanes from the right
(index 0 = rightmost).

With the travel direction ``u = (sin θ, cos θ)`` of the section (θ its SUMO angle), the left
normal ``n = (-u_Y, u_X)`` and ``O`` the point on the road's left edge at the section start:

- ``x = (P_front - O) · u``
- ``P_centre = P_front - (length / 2) (sin a, cos a)``
- ``y = -(P_centre - O) · n``  (distance to the right of the left edge)
- ``lane = floor(y / lane_width) + 1``, clipped to ``1..lanes`` — the lane holding the vehicle's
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

from analysis.tracks import lane_of

__all__ = ["RoadGeometry", "road_to_sumo", "same_lane_neighbours", "sumo_to_road"]


@dataclass(frozen=True)
class RoadGeometry:
    """Where the straight recorded section lies in SUMO's network coordinates.

    Attributes
    ----------
    origin_x, origin_y : float
        SUMO coordinates of the road's left edge at the section start [m].
    angle_deg : float
        SUMO navigational angle of the direction of travel [deg] (90 = +X).
    lane_width : float
        Width of every lane [m].
    lanes : int
        Number of lanes across the section, counting an auxiliary (on-ramp) lane.
    length : float
        Length of the recorded section [m].
    """

    origin_x: float
    origin_y: float
    angle_deg: float
    lane_width: float
    lanes: int
    length: float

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
    def from_net(
        cls, net_path: str | Path, *, edges: tuple[str, ...] = ("section",)
    ) -> RoadGeometry:
        """Read the geometry from a SUMO ``.net.xml``: the named edges form the straight section.

        The first edge's leftmost lane gives the origin and direction; the widest edge gives the
        number of lanes; the section length is the sum of the edges' lengths.

        Raises
        ------
        ValueError
            If an edge is missing from the file, naming the edge and the file.
        """
        root = ET.parse(net_path).getroot()
        found = {e.get("id"): e for e in root.iter("edge") if e.get("id") in edges}
        for name in edges:
            if name not in found:
                raise ValueError(f"{net_path}: edge {name!r} not found; expected edges {edges}")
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
            length=length,
        )


def sumo_to_road(
    x: np.ndarray,
    y: np.ndarray,
    angle_deg: np.ndarray,
    length: np.ndarray | float,
    geometry: RoadGeometry,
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
    geometry : RoadGeometry

    Returns
    -------
    x_road : ndarray [m], front bumper along travel from the section start
    y_road : ndarray [m], vehicle centre from the left edge
    lane : ndarray of int64, 1 = leftmost
    """
    u, n = geometry.direction, geometry.left_normal
    px = np.asarray(x, dtype=float) - geometry.origin_x
    py = np.asarray(y, dtype=float) - geometry.origin_y
    a = np.radians(np.asarray(angle_deg, dtype=float))
    half = np.asarray(length, dtype=float) / 2.0
    cx, cy = px - half * np.sin(a), py - half * np.cos(a)
    x_road = px * u[0] + py * u[1]
    y_road = -(cx * n[0] + cy * n[1])
    lane = lane_of(y_road, geometry.lane_width, geometry.lanes)
    return x_road, y_road, lane


def road_to_sumo(
    x: np.ndarray,
    y: np.ndarray,
    heading_rad: np.ndarray | float,
    length: np.ndarray | float,
    geometry: RoadGeometry,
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
    geometry : RoadGeometry

    Returns
    -------
    X, Y : ndarray [m], SUMO front-bumper centre (what ``vehicle.moveToXY`` takes)
    angle : ndarray [deg], SUMO navigational angle
    """
    u, n = geometry.direction, geometry.left_normal
    h = np.asarray(heading_rad, dtype=float)
    half = np.asarray(length, dtype=float) / 2.0
    # heading vector in SUMO coordinates: cos h along u, sin h to the left
    hx = np.cos(h) * u[0] + np.sin(h) * n[0]
    hy = np.cos(h) * u[1] + np.sin(h) * n[1]
    # centre along travel is x - half cos h; the centre is -y along the left normal
    along = np.asarray(x, dtype=float) - half * np.cos(h)
    cx = geometry.origin_x + along * u[0] - np.asarray(y, dtype=float) * n[0]
    cy = geometry.origin_y + along * u[1] - np.asarray(y, dtype=float) * n[1]
    fx, fy = cx + half * hx, cy + half * hy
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
