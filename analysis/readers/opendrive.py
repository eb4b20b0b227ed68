"""A road frame from an OpenDRIVE map: arc length along the road, and lanes from its sections.

The map's geometry (plan-view reference lines, lane sections, polynomial lane widths) is
evaluated by ``pyxodr-omega-prime``, a maintained fork of driskai's ``pyxodr`` used by the
omega-prime data format (ika, RWTH Aachen). It samples every reference line and lane boundary
at 0.1 m, exactly on the map's polynomials. SUMO's ``netconvert`` was measured as the
alternative and rejected: SUMO gives each lane one width per edge, so the RISEE on-ramp, whose
gore closes from 4.1 m to nothing, comes out up to 3.6 m off (``bench/risee_map.py``,
``docs/trajectory_core.md``).

The frame, :class:`LaneFrame`, is built on the longest chain of roads linked
predecessor-to-successor, for traffic on its right-hand side (negative lane ids, driving in the
direction of the reference line: right-hand traffic):

* ``s`` [m]: arc length along the chain's reference line from the start of its first road;
  positions before or after the chain extend its end segments.
* lanes: the chain's lanes of type ``driving`` on the right-hand side, numbered 1, 2, ... from
  the reference line outwards (1 = leftmost in the direction of travel). Each road must link
  its n-th driving lane to the n-th of the next road (checked against the map's lane links).
* ``y`` [m]: lateral position measured across driving lanes only: the summed widths of the
  driving lanes left of the car's lane, plus the car's distance from its lane's left
  boundary. Lanes of other types between them (the restricted gore between an on-ramp and the
  main road) are left out, so a car following a converging ramp keeps a constant ``y``, as it
  would on a straight road. A point outside every driving lane (on a gore or a shoulder)
  belongs to the nearest one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from analysis.tracks import TrackDataError

__all__ = ["LaneFrame", "load_lane_frame"]

#: Sampling step of the reference lines and lane boundaries [m].
RESOLUTION_M = 0.1


@dataclass(frozen=True)
class LaneFrame:
    """The road frame of one chain of OpenDRIVE roads (module docstring).

    Attributes
    ----------
    source : str
        The map file.
    xy : ndarray of shape (n, 2)
        Reference-line samples in map coordinates [m].
    s : ndarray of shape (n,)
        Arc length of each sample along the chain [m].
    inner, outer : ndarray of shape (lanes, n)
        Signed lateral offset (+ left of the reference line) of each driving lane's inner
        (left) and outer (right) boundary at each sample [m]; equal where a lane has no width.
    roads : tuple of str
        Road ids of the chain, in order.
    lane_ids : tuple of tuple of int
        Per road, the OpenDRIVE ids of lanes 1, 2, ...
    """

    source: str
    xy: np.ndarray
    s: np.ndarray
    inner: np.ndarray
    outer: np.ndarray
    roads: tuple[str, ...]
    lane_ids: tuple[tuple[int, ...], ...]

    @property
    def lanes(self) -> int:
        return int(self.inner.shape[0])

    @property
    def length(self) -> float:
        """Length of the chain [m]."""
        return float(self.s[-1])

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s`` [m] and signed lateral offset ``t`` [m, + left] of map points.

        Each point goes to the nearest reference segment (the segments either side of its
        nearest sample); the end segments extend beyond the chain's ends.
        """
        from scipy.spatial import cKDTree

        pts = np.column_stack((np.asarray(x, dtype=float), np.asarray(y, dtype=float)))
        nearest = cKDTree(self.xy).query(pts)[1]
        n_seg = len(self.xy) - 1
        best_s = np.empty(len(pts))
        best_t = np.empty(len(pts))
        best_d = np.full(len(pts), np.inf)
        for seg in (np.clip(nearest - 1, 0, n_seg - 1), np.clip(nearest, 0, n_seg - 1)):
            a, b = self.xy[seg], self.xy[seg + 1]
            ab = b - a
            seg_len = np.hypot(ab[:, 0], ab[:, 1])
            along = ((pts - a) * ab).sum(axis=1) / seg_len
            lo = np.where(seg == 0, -np.inf, 0.0)  # extend the first and last segments
            hi = np.where(seg == n_seg - 1, np.inf, seg_len)
            u = np.clip(along, lo, hi)
            foot = a + ab * (u / seg_len)[:, None]
            off = pts - foot
            # + left of the direction of travel: the cross product of ab and (p - a).
            t = (ab[:, 0] * off[:, 1] - ab[:, 1] * off[:, 0]) / seg_len
            d = np.hypot(off[:, 0], off[:, 1])
            better = d < best_d
            best_d = np.where(better, d, best_d)
            best_s = np.where(better, self.s[seg] + u, best_s)
            best_t = np.where(better, t, best_t)
        return best_s, best_t

    def boundaries(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inner and outer boundary offsets of every lane at arc lengths ``s`` [m].

        Returns arrays of shape (lanes, len(s)); beyond the chain's ends they are held at
        the end values.
        """
        inner = np.stack([np.interp(s, self.s, row) for row in self.inner])
        outer = np.stack([np.interp(s, self.s, row) for row in self.outer])
        return inner, outer

    def road_coordinates(
        self, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Road-frame ``s`` [m], lane (1 = leftmost), ``y`` [m] and whether inside that lane.

        ``y`` is measured across driving lanes only (module docstring); a point outside every
        driving lane belongs to the nearest one (``inside`` is False for it).
        """
        s, t = self.project(x, y)
        inner, outer = self.boundaries(s)
        inside = (t[None, :] <= inner) & (t[None, :] > outer) & (inner > outer)
        # distance to each lane's interval (0 inside); lanes without width are never nearest
        dist = np.maximum(np.maximum(t[None, :] - inner, outer - t[None, :]), 0.0)
        dist = np.where(inner > outer, dist, np.inf)
        k = np.argmin(dist, axis=0)
        cols = np.arange(len(s))
        width = np.where(inner > outer, inner - outer, 0.0)
        left_of = np.cumsum(width, axis=0) - width  # summed widths of the lanes to the left
        y_road = left_of[k, cols] + (inner[k, cols] - t)
        return s, k + 1, y_road, np.asarray(inside.any(axis=0))


def _signed_offsets(line: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Lateral offset of each point of ``line`` from the same sample of ``ref`` [m, + left]."""
    tangent = np.gradient(ref, axis=0)
    tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    d = line - ref
    return tangent[:, 0] * d[:, 1] - tangent[:, 1] * d[:, 0]


def _chain(roads: dict[str, Any], source: str) -> list[str]:
    """The longest chain of roads linked by unique successor and predecessor ids."""

    def length(chain: list[str]) -> float:
        return sum(float(roads[r].road_xml.attrib["length"]) for r in chain)

    best: list[str] = []
    for rid, road in roads.items():
        preds = [p for p in getattr(road, "predecessor_ids", set()) if p in roads]
        if preds:
            continue
        chain = [rid]
        while True:
            succ = [q for q in getattr(roads[chain[-1]], "successor_ids", set()) if q in roads]
            if len(succ) != 1 or succ[0] in chain:
                break
            chain.append(succ[0])
        if not best or length(chain) > length(best):
            best = chain
    if not best:
        raise TrackDataError("the map has no road that starts a chain", source=source)
    return best


def _build(path: str) -> LaneFrame:
    try:
        from pyxodr_omega_prime.road_objects.network import RoadNetwork
    except ImportError:  # pragma: no cover - a dependency of the package
        raise TrackDataError(
            "reading OpenDRIVE maps needs pyxodr-omega-prime (pip install pyxodr-omega-prime)",
            source=path,
        ) from None
    try:
        network = RoadNetwork(path, resolution=RESOLUTION_M)
        roads = {r.id: r for r in network.get_roads()}
    except Exception as exc:  # the library raises many kinds on a malformed map
        raise TrackDataError(
            f"cannot read the OpenDRIVE map ({exc.__class__.__name__}: {exc})", source=path
        ) from None
    chain = _chain(roads, path)
    xy_parts: list[np.ndarray] = []
    s_parts: list[np.ndarray] = []
    inner_parts: list[np.ndarray] = []
    outer_parts: list[np.ndarray] = []
    lane_ids: list[tuple[int, ...]] = []
    offset = 0.0
    driving_lanes = None
    for rid in chain:
        road = roads[rid]
        if len(road.lane_sections) == 0:
            raise TrackDataError(f"road {rid} has no lane section", source=path)
        for section in road.lane_sections:
            ref = np.asarray(section.lane_section_reference_line, dtype=float)
            driving = sorted(
                (lane for lane in section.lanes if lane.id < 0 and lane.type == "driving"),
                key=lambda lane: -lane.id,
            )
            if not driving:
                raise TrackDataError(
                    f"road {rid} has no right-hand driving lane; expected right-hand traffic",
                    source=path,
                )
            if driving_lanes is None:
                driving_lanes = len(driving)
            elif len(driving) != driving_lanes:
                raise TrackDataError(
                    f"road {rid} has {len(driving)} right-hand driving lanes, the road before "
                    f"it {driving_lanes}; lanes must continue one to one",
                    source=path,
                )
            if lane_ids:
                prev_ids = lane_ids[-1]
                for k, lane in enumerate(driving):
                    linked = [p for p in lane.predecessor_ids if p in prev_ids]
                    if linked and linked != [prev_ids[k]]:
                        raise TrackDataError(
                            f"road {rid} lane {lane.id} links to lane {linked} of the road "
                            f"before it, not to lane {prev_ids[k]}: the lanes cross",
                            source=path,
                        )
            lane_ids.append(tuple(lane.id for lane in driving))
            step = np.hypot(*np.diff(ref, axis=0).T)
            s = offset + np.concatenate(([0.0], np.cumsum(step)))
            inner = [_signed_offsets(np.asarray(lane.lane_reference_line), ref) for lane in driving]
            outer = [_signed_offsets(np.asarray(lane.boundary_line), ref) for lane in driving]
            start = 1 if xy_parts else 0  # a road's first sample repeats the last one's end
            xy_parts.append(ref[start:])
            s_parts.append(s[start:])
            inner_parts.append(np.array(inner)[:, start:])
            outer_parts.append(np.array(outer)[:, start:])
            offset = float(s[-1])
    return LaneFrame(
        source=path,
        xy=np.concatenate(xy_parts),
        s=np.concatenate(s_parts),
        inner=np.concatenate(inner_parts, axis=1),
        outer=np.concatenate(outer_parts, axis=1),
        roads=tuple(chain),
        lane_ids=tuple(lane_ids),
    )


@lru_cache(maxsize=8)
def _cached(path: str, mtime_ns: int, size: int) -> LaneFrame:
    return _build(path)


def load_lane_frame(path: str | Path) -> LaneFrame:
    """The :class:`LaneFrame` of an OpenDRIVE map (built once per file version, then cached)."""
    path = Path(path)
    if not path.is_file():
        raise TrackDataError("no such OpenDRIVE map", source=str(path))
    stat = path.stat()
    return _cached(str(path), stat.st_mtime_ns, stat.st_size)
