"""highD recordings: ``XX_tracks.csv`` with ``XX_tracksMeta.csv`` (and ``XX_recordingMeta.csv``).

highD (Krajewski et al., 2018) is filmed from a drone over a straight German motorway, in metres,
at 25 Hz, with both driving directions in one image. Image axes: ``x`` to the right, ``y``
downwards; ``x, y`` is the upper-left corner of the bounding box, ``width`` its extent along
``x`` (the vehicle's length) and ``height`` along ``y`` (the vehicle's width).

Each driving direction becomes its own site (``location = "highd-XX-dir1"`` / ``"-dir2"``), and
is turned into the canonical road frame so that ``x`` grows with travel and ``y`` is measured
from the left edge of the carriageway in the direction of travel (the median side):

* direction 2 (lower half, moving right): ``x = x_img + width`` (front bumper),
  ``y = y_centre - left_edge`` with the left edge the carriageway's upper marking;
* direction 1 (upper half, moving left): ``x = x_end - x_img`` with ``x_end`` the largest
  ``x_img + width`` of the recording (front bumper, measured backwards), and
  ``y = left_edge - y_centre`` with the left edge the carriageway's lower marking.

Lanes are renumbered 1 = leftmost per direction. Lane markings come from ``recordingMeta``
when present, else from the extent of the vehicles of that direction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from analysis.readers._text import check_frame_order, diagnose_numeric, open_text
from analysis.tracks import TrackDataError, Tracks, from_frame

__all__ = ["HIGHD_FPS", "TRACKS_COLUMNS", "read_highd"]

#: highD's frame rate when ``recordingMeta`` does not say otherwise [Hz].
HIGHD_FPS = 25.0

TRACKS_COLUMNS = (
    "frame",
    "id",
    "x",
    "y",
    "width",
    "height",
    "xVelocity",
    "yVelocity",
    "xAcceleration",
    "yAcceleration",
    "precedingId",
    "followingId",
    "laneId",
)
META_COLUMNS = ("id", "drivingDirection")


def _read_csv(path: Path, needed: tuple[str, ...], what: str) -> pd.DataFrame:
    if not path.is_file():
        raise TrackDataError(
            f"{what} not found; expected it beside the tracks file", source=str(path)
        )
    with open_text(path) as fh:
        header = [c.strip() for c in fh.readline().rstrip("\r\n").split(",")]
    missing = [c for c in needed if c not in header]
    if missing:
        raise TrackDataError(
            f"missing column(s) {missing}; expected the highD {what} columns",
            source=str(path),
            line=1,
        )
    try:
        with open_text(path) as fh:
            df = pd.read_csv(
                fh, usecols=list(needed), dtype=dict.fromkeys(needed, np.float64), engine="c"
            )
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError, OSError):
        raise diagnose_numeric(
            path, columns=header, sep=",", first_data_line=2, numeric=frozenset(needed)
        ) from None
    if len(df) == 0:
        raise TrackDataError(f"the {what} has no data rows", source=str(path))
    if not np.isfinite(df.to_numpy()).all():
        raise diagnose_numeric(
            path, columns=header, sep=",", first_data_line=2, numeric=frozenset(needed)
        )
    return df


def _recording_meta(path: Path) -> tuple[float, list[float] | None, list[float] | None]:
    """Frame rate and the upper/lower lane markings [m], when the recording meta exists."""
    if not path.is_file():
        return HIGHD_FPS, None, None
    with open_text(path) as fh:
        meta = pd.read_csv(fh, dtype=str)
    if len(meta) == 0:
        return HIGHD_FPS, None, None
    row = meta.iloc[0]

    def markings(name: str) -> list[float] | None:
        text = row.get(name)
        if not isinstance(text, str) or not text.strip():
            return None
        try:
            return sorted(float(v) for v in text.split(";"))
        except ValueError:
            raise TrackDataError(
                f"{text!r} is not a ';'-separated list of numbers",
                source=str(path),
                line=2,
                column=name,
            ) from None

    try:
        fps = float(row.get("frameRate", HIGHD_FPS))
    except ValueError:
        raise TrackDataError(
            "frameRate is not a number", source=str(path), line=2, column="frameRate"
        ) from None
    return fps, markings("upperLaneMarkings"), markings("lowerLaneMarkings")


def read_highd(path: str | Path) -> list[Tracks]:
    """Read one highD recording from its ``XX_tracks.csv`` path, one :class:`Tracks` a direction."""
    path = Path(path)
    stem = path.name.removesuffix(".gz").removesuffix(".csv")
    if not stem.endswith("_tracks"):
        raise TrackDataError("expected a highD file named XX_tracks.csv", source=str(path))
    prefix = stem.removesuffix("_tracks")
    tracks = _read_csv(path, TRACKS_COLUMNS, "tracks file")
    meta = _read_csv(path.with_name(f"{prefix}_tracksMeta.csv"), META_COLUMNS, "tracksMeta")
    fps, upper, lower = _recording_meta(path.with_name(f"{prefix}_recordingMeta.csv"))

    direction_of = dict(
        zip(meta["id"].astype(np.int64), meta["drivingDirection"].astype(int), strict=True)
    )
    vid = tracks["id"].to_numpy(np.int64)
    unknown = np.setdiff1d(np.unique(vid), np.fromiter(direction_of, np.int64))
    if unknown.size:
        raise TrackDataError(
            f"vehicle {unknown[0]} has no row in tracksMeta; expected every id there",
            source=str(path),
            column="id",
        )
    direction = np.array([direction_of[v] for v in np.unique(vid)])[
        np.searchsorted(np.unique(vid), vid)
    ]
    check_frame_order(vid, tracks["frame"].to_numpy(np.int64), source=str(path), first_data_line=2)

    x_img = tracks["x"].to_numpy()
    length = tracks["width"].to_numpy()
    width = tracks["height"].to_numpy()
    y_centre = tracks["y"].to_numpy() + width / 2
    x_end = float(np.max(x_img + length))
    lane_img = tracks["laneId"].to_numpy(np.int64)
    out = []
    for d in (1, 2):
        rows = direction == d
        if not rows.any():
            continue
        if d == 2:
            x = x_img[rows] + length[rows]
            left = lower[0] if lower else float(np.min(y_centre[rows] - width[rows] / 2))
            y = y_centre[rows] - left
            lane = lane_img[rows] - lane_img[rows].min() + 1
            sign = 1.0
        else:
            x = x_end - x_img[rows]
            left = upper[-1] if upper else float(np.max(y_centre[rows] + width[rows] / 2))
            y = left - y_centre[rows]
            lane = lane_img[rows].max() - lane_img[rows] + 1
            sign = -1.0
        vx = tracks["xVelocity"].to_numpy()[rows]
        vy = tracks["yVelocity"].to_numpy()[rows]
        canon = pd.DataFrame(
            {
                "vehicle_id": vid[rows],
                "frame": tracks["frame"].to_numpy(np.int64)[rows],
                "x": x,
                "y": y,
                "speed": np.hypot(vx, vy),
                "accel": sign * tracks["xAcceleration"].to_numpy()[rows],
                "lane": lane,
                "length": length[rows],
                "width": width[rows],
                "preceding": tracks["precedingId"].to_numpy(np.int64)[rows],
                "following": tracks["followingId"].to_numpy(np.int64)[rows],
            }
        )
        out.append(from_frame(canon, fps=fps, source=str(path), location=f"highd-{prefix}-dir{d}"))
    return out
