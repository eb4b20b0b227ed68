"""SUMO floating-car data (``sumo --fcd-output FILE``) into the canonical table.

Each ``<timestep time="...">`` holds ``<vehicle id x y angle speed [acceleration] [lane]
[length] [width] .../>``; ``x``/``y`` are the front-bumper centre in network coordinates [m],
``angle`` the navigational heading [deg]. Persons and containers are ignored.

Road frame (DESIGN §3), for a straight section:

- with ``geometry`` (:class:`analysis.sumo_geometry.SumoRoad`, e.g. from
  :func:`analysis.simulation.write_scenario` or ``SumoRoad.from_net``) the conversion is
  exact (:func:`analysis.sumo_geometry.sumo_to_road`);
- without it the geometry is estimated from the file: the direction of travel is the mean
  heading; ``x`` is measured from the smallest front-bumper position along it; the lane width
  and the left edge come from the lateral positions of vehicles per SUMO lane (lane ids
  ``EDGE_INDEX``, numbered from the left by the largest index seen on the edge), which assumes
  every edge's leftmost lane is used at least once. Without lane ids the lane width is SUMO's
  default 3.2 m and the left edge is half a lane left of the leftmost vehicle centre.

``length``/``width`` are 0 (unknown) unless the file has them (``--fcd-output.attributes``).
``accel`` is 0 where the file has no ``acceleration`` (``--fcd-output.acceleration``); features
recompute derivatives anyway. ``preceding``/``following`` are the nearest vehicle ahead/behind in
the same lane and frame. Integer SUMO ids are kept; other ids are numbered 1, 2, ... in order of
first appearance (``Tracks.meta["sumo_ids"]`` maps back). ``fps`` is ``1 / step``.
"""

from __future__ import annotations

import gzip
import math
import xml.parsers.expat
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from analysis.road import front_to_centre
from analysis.tracks import CANONICAL_COLUMNS, TrackDataError, Tracks, from_frame

if TYPE_CHECKING:
    from analysis.sumo_geometry import SumoRoad

__all__ = ["read_sumo_fcd"]

_REQUIRED = ("id", "x", "y", "angle", "speed")
_OPTIONAL = ("acceleration", "length", "width")
#: SUMO's default lane width [m], used when nothing better is known.
SUMO_DEFAULT_LANE_WIDTH = 3.2


class _Collector:
    """Expat handlers collecting vehicle rows, checking each attribute where it is read."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.parser = xml.parsers.expat.ParserCreate()
        self.parser.StartElementHandler = self.start
        self.time: float | None = None
        self.times: list[float] = []
        self.cols: dict[str, list[float]] = {k: [] for k in ("t", *_REQUIRED[1:], *_OPTIONAL)}
        self.ids: list[str] = []
        self.types: list[str] = []
        self.lanes: list[str] = []
        self.has = dict.fromkeys(_OPTIONAL, False)
        self.root_seen = False

    def _number(self, attrs: dict[str, str], name: str, *, required: bool) -> float:
        line = self.parser.CurrentLineNumber
        if name not in attrs:
            if required:
                raise TrackDataError(
                    f"<vehicle> lacks attribute {name!r}", source=self.source, line=line,
                    column=name,
                )  # fmt: skip
            return 0.0
        try:
            value = float(attrs[name])
        except ValueError:
            raise TrackDataError(
                f"value {attrs[name]!r} is not a number", source=self.source, line=line,
                column=name,
            ) from None  # fmt: skip
        if not math.isfinite(value):
            raise TrackDataError(
                f"value {attrs[name]!r} is not finite", source=self.source, line=line, column=name
            )
        return value

    def start(self, tag: str, attrs: dict[str, str]) -> None:
        if not self.root_seen:
            self.root_seen = True
            if tag != "fcd-export":
                raise TrackDataError(
                    f"root element is <{tag}>; expected <fcd-export> (sumo --fcd-output)",
                    source=self.source,
                    line=self.parser.CurrentLineNumber,
                )
            return
        if tag == "timestep":
            t = self._number(attrs, "time", required=True)
            if self.time is not None and t <= self.time:
                raise TrackDataError(
                    f"time {t} does not increase (previous {self.time}); expected increasing "
                    "timesteps",
                    source=self.source,
                    line=self.parser.CurrentLineNumber,
                    column="time",
                )
            self.time = t
            self.times.append(t)
            return
        if tag != "vehicle":
            return
        if self.time is None:
            raise TrackDataError(
                "<vehicle> outside a <timestep>",
                source=self.source,
                line=self.parser.CurrentLineNumber,
            )
        if "id" not in attrs:
            raise TrackDataError(
                "<vehicle> lacks attribute 'id'",
                source=self.source,
                line=self.parser.CurrentLineNumber,
                column="id",
            )
        self.ids.append(attrs["id"])
        self.lanes.append(attrs.get("lane", ""))
        self.types.append(attrs.get("type", ""))
        self.cols["t"].append(self.time)
        for name in _REQUIRED[1:]:
            self.cols[name].append(self._number(attrs, name, required=True))
        for name in _OPTIONAL:
            self.has[name] |= name in attrs
            self.cols[name].append(self._number(attrs, name, required=False))


def _open(path: Path):  # noqa: ANN202 - a binary file object
    with path.open("rb") as f:
        magic = f.read(2)
    return gzip.open(path, "rb") if magic == b"\x1f\x8b" else path.open("rb")


def _estimate_geometry(
    X: np.ndarray, Y: np.ndarray, angle: np.ndarray, length: np.ndarray, lanes: list[str]
) -> SumoRoad:
    """Straight-road geometry from the data themselves (see the module docstring)."""
    from analysis.sumo_geometry import SumoRoad

    a = np.radians(angle)
    mean = np.array([np.sin(a).mean(), np.cos(a).mean()])
    u = mean / np.hypot(*mean)
    n = np.array([-u[1], u[0]])
    along = X * u[0] + Y * u[1]
    # SUMO's navigational angle a is the heading π/2 - a of the (X, Y) frame
    cx, cy = front_to_centre(X, Y, length, np.pi / 2 - a)
    lateral = cx * n[0] + cy * n[1]  # positive = left
    lane_ids = pd.Series(lanes, dtype=object)
    edge = lane_ids.str.rpartition("_")[0]
    index = pd.to_numeric(lane_ids.str.rpartition("_")[2], errors="coerce")
    usable = (lane_ids != "") & ~lane_ids.str.startswith(":") & index.notna()
    width, left, lanes_count = SUMO_DEFAULT_LANE_WIDTH, float(lateral.max()), 1
    if usable.any():
        top = index[usable].groupby(edge[usable]).transform("max")
        lane_no = (top - index[usable] + 1).astype(int)
        med = pd.Series(lateral[usable.to_numpy()]).groupby(lane_no.to_numpy()).median()
        lanes_count = int(top.max() + 1)
        if len(med) >= 2:
            # lateral median falls by one lane width per lane to the right
            fitted = float(-np.polyfit(med.index.to_numpy(float), med.to_numpy(), 1)[0])
            # a lane id inconsistent with positions gives nonsense: keep the default then
            if 1.0 <= fitted <= 6.0:
                width = fitted
        left = float(np.mean(med.to_numpy() + (med.index.to_numpy() - 0.5) * width))
    else:
        left = float(lateral.max()) + width / 2
        lanes_count = int(np.floor((left - lateral.min()) / width)) + 1
    origin = along.min() * u + left * n
    return SumoRoad(
        origin_x=float(origin[0]),
        origin_y=float(origin[1]),
        angle_deg=float(np.degrees(np.arctan2(u[0], u[1]))),
        lane_width=width,
        lanes=max(lanes_count, 1),
        length_m=float(np.ptp(along)),
    )


def read_sumo_fcd(
    path: str | Path,
    *,
    geometry: SumoRoad | None = None,
    sizes: Mapping[str, tuple[float, float]] | None = None,
) -> list[Tracks]:
    """Read a SUMO FCD XML file (``.gz`` accepted) into one :class:`Tracks`.

    Parameters
    ----------
    path : str or Path
    geometry : SumoRoad, optional
        The section's geometry for an exact conversion; estimated from the file when None.
    sizes : mapping, optional
        ``(length, width)`` [m] per SUMO vehicle type id (the FCD ``type`` attribute), used where
        the file itself has no ``length``/``width`` (SUMO cannot write them to FCD).

    Raises
    ------
    TrackDataError
        Malformed XML, a missing or non-numeric attribute, timesteps not increasing, off a
        regular step, or no vehicles; the message names the file, line and attribute.
    """
    from analysis.sumo_geometry import same_lane_neighbours, sumo_to_road

    path = Path(path)
    source = str(path)
    c = _parse(path, source)
    step, frame = _frames(c, source)
    meta: dict[str, object] = {"generator": "sumo fcd-output", "step_s": step}
    vid = _vehicle_numbers(c, meta)
    X, Y = np.asarray(c.cols["x"]), np.asarray(c.cols["y"])
    angle = np.asarray(c.cols["angle"])
    length, width = _sizes(c, sizes)
    if geometry is None:
        geometry = _estimate_geometry(X, Y, angle, length, c.lanes)
        meta["geometry"] = "estimated"
    else:
        meta["geometry"] = "given"
    x_road, y_road, lane = sumo_to_road(X, Y, angle, length, geometry)
    df = pd.DataFrame(
        {
            "vehicle_id": vid,
            "frame": frame,
            "x": x_road,
            "y": y_road,
            "speed": np.asarray(c.cols["speed"]),
            "accel": np.asarray(c.cols["acceleration"]),
            "lane": lane,
            "length": length,
            "width": width,
        }
    )
    df["preceding"], df["following"] = same_lane_neighbours(df)
    return [from_frame(df[list(CANONICAL_COLUMNS)], fps=1.0 / step, source=source, meta=meta)]


def _parse(path: Path, source: str) -> _Collector:
    """The file's rows, parsed; refuses malformed XML, an unreadable file, or no vehicles."""
    c = _Collector(source)
    try:
        with _open(path) as f:
            c.parser.ParseFile(f)
    except xml.parsers.expat.ExpatError as err:
        raise TrackDataError(
            f"malformed XML: {xml.parsers.expat.errors.messages[err.code]}",
            source=source,
            line=err.lineno,
        ) from None
    except (OSError, EOFError) as err:
        raise TrackDataError(f"cannot read: {err}", source=source) from None
    if not c.ids:
        raise TrackDataError("no <vehicle> rows; expected SUMO FCD output", source=source)
    return c


def _frames(c: _Collector, source: str) -> tuple[float, np.ndarray]:
    """The step [s] (the smallest between timesteps) and every row's frame ``t / step``;
    refuses a time off the step."""
    times = np.asarray(c.times)
    step = float(np.min(np.diff(times))) if len(times) > 1 else 1.0
    t = np.asarray(c.cols["t"])
    frame_f = t / step
    frame = np.round(frame_f).astype(np.int64)
    off = np.abs(frame_f - frame) > 1e-3
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise TrackDataError(
            f"time {t[i]} is not a multiple of the step {step}; expected regular timesteps",
            source=source,
            column="time",
        )
    return step, frame


def _vehicle_numbers(c: _Collector, meta: dict[str, object]) -> np.ndarray:
    """Every row's vehicle id: SUMO's own when all are positive integers, else 1, 2, ... in
    order of appearance (the SUMO ids then go to ``meta["sumo_ids"]``)."""
    ids = pd.Series(c.ids)
    numeric = pd.to_numeric(ids, errors="coerce")
    if numeric.notna().all() and (numeric == numeric.round()).all() and (numeric > 0).all():
        return numeric.to_numpy(dtype=np.int64)
    codes, uniques = pd.factorize(ids, sort=False)
    meta["sumo_ids"] = {int(k + 1): str(s) for k, s in enumerate(uniques)}
    return codes.astype(np.int64) + 1


def _sizes(
    c: _Collector, sizes: Mapping[str, tuple[float, float]] | None
) -> tuple[np.ndarray, np.ndarray]:
    """Every row's length and width [m]: the file's, or where it has none (0) its type's."""
    length = np.asarray(c.cols["length"])
    width = np.asarray(c.cols["width"])
    if sizes:
        vtype = pd.Series(c.types)
        known = vtype.isin(list(sizes))
        given_l = vtype.map(lambda k: sizes[k][0] if k in sizes else 0.0).to_numpy(float)
        given_w = vtype.map(lambda k: sizes[k][1] if k in sizes else 0.0).to_numpy(float)
        length = np.where(known & (length == 0), given_l, length)
        width = np.where(known & (width == 0), given_w, width)
    return length, width
