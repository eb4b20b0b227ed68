"""RISEE scenario files into the canonical road frame (``--format risee``).

RISEE (Wu, Chen, Wang, Chen, Meng, Shen, ITSC 2025, doi 10.1109/ITSC60802.2025.11423845; CC BY
4.0) replays drone-recorded highway-merge traffic in a driving simulator. Each
``scenario_NNN.csv`` has one row per frame (``Frame``, ``Time(MS)``, 60 Hz) with the ego's
type, size (``SizeX`` length, ``SizeY`` width, m), centre ``PosX, PosY`` (m, map frame), yaw
``RotZ`` (rad), speed and acceleration, then ``Actor_<n>_...`` groups (type, size, centre, yaw)
for up to four surrounding vehicles. The site's OpenDRIVE map ``map.xodr`` sits in the data
folder (beside the file or one level up), or is given.

Conversion (docs/trajectory_core.md, "RISEE"):

* **Road frame** from the map (:mod:`analysis.readers.opendrive`): ``x`` is the arc length
  along the road of the *front bumper* (centre + half the length along the yaw), ``y`` the
  centre's lateral position across the map's driving lanes from the left edge, ``lane`` the
  map's driving lane (1 = leftmost).
* **Ids**: the ego is vehicle 1 (:data:`EGO_ID`), actor ``n`` is vehicle ``n``.
* **Absent actors**: a frame whose cells of an actor are all empty, or whose size or position
  is zero, does not have that actor. Some cells empty and others not is an error.
* **Simulator artefacts** (:func:`artefact_trim`): every track starts with a spawn (0 to about
  20 m/s in under a second, 80–180 m/s²) and some end with an artificial stop. Frames are
  dropped from the start up to the last frame within the first 3 s, and from the first frame
  within the last 2 s to the end, at which the acceleration along the path exceeds 6 m/s²
  (speed from positions differenced over 0.1 s), plus 0.2 s of margin; tracks shorter than 1 s
  after that are left out. 6 m/s² is beyond what drivers do in normal highway driving and far
  below the spawn's jumps.
* ``speed`` is the file's for the ego and from positions for actors; ``accel`` is the ego's
  recorded ``LinearAccelerationX`` (0 for actors); ``preceding``/``following`` are 0 (not
  recorded). Features recompute their own derivatives and neighbours anyway.

Errors name the file, the line and the column, like the other readers.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from analysis.readers._text import open_text
from analysis.road import centre_to_front
from analysis.tracks import TrackDataError, Tracks, from_frame

if TYPE_CHECKING:  # the map reader is imported only when a file is read
    from analysis.readers.opendrive import LaneFrame

__all__ = [
    "ARTEFACT_ACCEL_MPS2",
    "EGO_ID",
    "MAP_NAME",
    "artefact_trim",
    "find_map",
    "is_risee_header",
    "read_risee",
]

EGO_ID = 1
MAP_NAME = "map.xodr"
#: Acceleration along the path beyond which a frame near a track's start or end is a simulator
#: artefact, not driving [m/s²].
ARTEFACT_ACCEL_MPS2 = 6.0
#: Windows at the start (spawn) and end (stop) of a track searched for artefacts [s].
SPAWN_WINDOW_S, STOP_WINDOW_S = 3.0, 2.0
#: Frames dropped beyond the last (first) artefact frame [s].
ARTEFACT_MARGIN_S = 0.2
#: Base of the speed and acceleration differences used to find artefacts [s].
ARTEFACT_BASE_S = 0.1
#: Tracks shorter than this after trimming are left out [s].
MIN_TRACK_S = 1.0
#: A vehicle whose centre lies more than this outside every driving lane in more than
#: :data:`OFF_MAP_SHARE` of its frames means the map does not fit the file [m].
OFF_MAP_M, OFF_MAP_SHARE = 2.0, 0.05

_GROUP_FIELDS = ("Type", "SizeX(M)", "SizeY(M)", "PosX(M)", "PosY(M)", "RotZ(R)")
_NUMERIC_FIELDS = _GROUP_FIELDS[1:]
_EGO_EXTRA = ("Speed(M/S)",)
_HEADER_START = ("Frame", "Time(MS)", "Ego_Type")


def is_risee_header(first_line: str) -> bool:
    """Whether a CSV header line is a RISEE scenario file's."""
    fields = [f.strip() for f in first_line.split(",")]
    return tuple(fields[:3]) == _HEADER_START


def find_map(path: Path) -> Path:
    """``map.xodr`` beside the file or in its parent folder (RISEE's ``trajectories/``)."""
    for folder in (path.parent, path.parent.parent):
        candidate = folder / MAP_NAME
        if candidate.is_file():
            return candidate
    raise TrackDataError(
        f"no {MAP_NAME} beside the file or in its parent folder; the RISEE road frame needs "
        "the site's OpenDRIVE map (give it with map_path)",
        source=str(path),
    )


def _groups(header: list[str], source: str) -> list[str]:
    actors = sorted({int(m.group(1)) for c in header if (m := re.match(r"Actor_(\d+)_", c))})
    if EGO_ID in actors:
        raise TrackDataError(
            f"an actor is numbered {EGO_ID}, the id this reader gives the ego",
            source=source,
            line=1,
        )
    groups = ["Ego", *(f"Actor_{n}" for n in actors)]
    needed = ["Frame", "Time(MS)"]
    for g in groups:
        needed += [f"{g}_{f}" for f in _GROUP_FIELDS]
    needed += [f"Ego_{f}" for f in _EGO_EXTRA]
    missing = [c for c in needed if c not in header]
    if missing:
        raise TrackDataError(
            f"missing column(s) {missing[:6]}; expected RISEE's Frame, Time(MS), Ego_... and "
            "Actor_<n>_... groups (Type, SizeX(M), SizeY(M), PosX(M), PosY(M), RotZ(R))",
            source=source,
            line=1,
        )
    return groups


def _diagnose(path: Path, header: list[str]) -> TrackDataError:
    """The first line with a wrong field count or a bad numeric cell (parse failed)."""
    numeric = {c for c in header if not c.endswith("_Type")}
    with open_text(path) as fh:
        reader = csv.reader(fh)
        next(reader, None)
        for lineno, fields in enumerate(reader, start=2):
            if not fields:
                continue
            if len(fields) != len(header):
                return TrackDataError(
                    f"{len(fields)} fields; expected {len(header)} as in the header",
                    source=str(path),
                    line=lineno,
                )
            for name, value in zip(header, fields, strict=True):
                if name not in numeric:
                    continue
                if value.strip() == "" and name.startswith("Actor_"):
                    continue  # an absent actor
                try:
                    ok = np.isfinite(float(value))
                except ValueError:
                    ok = False
                if not ok:
                    hint = "" if value.strip() else " (only an absent actor's cells may be empty)"
                    return TrackDataError(
                        f"{value.strip()!r} is not a finite number; expected a number{hint}",
                        source=str(path),
                        line=lineno,
                        column=name,
                    )
    return TrackDataError("could not parse the file; expected RISEE rows", source=str(path))


def _read_table(path: Path) -> tuple[pd.DataFrame, list[str], list[str]]:
    with open_text(path) as fh:
        header = [c.strip() for c in fh.readline().rstrip("\r\n").split(",")]
    groups = _groups(header, str(path))
    dtypes = {c: (str if c.endswith("_Type") else np.float64) for c in header}
    try:
        with open_text(path) as fh:
            table = pd.read_csv(fh, dtype=dtypes, engine="c", keep_default_na=True)
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
        raise _diagnose(path, header) from None
    if len(table) == 0:
        raise TrackDataError("the file has no data rows; expected frames", source=str(path))
    numeric = [c for c in header if not c.endswith("_Type")]
    values = table[numeric].to_numpy()
    if np.isinf(values).any():
        raise _diagnose(path, header)
    required = ["Frame", "Time(MS)", *(f"Ego_{f}" for f in (*_NUMERIC_FIELDS, *_EGO_EXTRA))]
    holes = table[required].isna().to_numpy()
    if holes.any():
        row, col = np.argwhere(holes)[0]
        raise TrackDataError(
            "empty cell; expected a number (the ego is recorded in every frame)",
            source=str(path),
            line=int(row) + 2,
            column=required[int(col)],
        )
    return table, header, groups


def _frames_and_fps(table: pd.DataFrame, source: str) -> tuple[np.ndarray, float]:
    frame_f = table["Frame"].to_numpy()
    frame = np.round(frame_f).astype(np.int64)
    bad = np.flatnonzero(frame_f != frame)
    if bad.size:
        raise TrackDataError(
            f"{frame_f[bad[0]]} is not an integer frame number",
            source=source,
            line=int(bad[0]) + 2,
            column="Frame",
        )
    step = np.diff(frame)
    back = np.flatnonzero(step <= 0)
    if back.size:
        raise TrackDataError(
            f"frame {frame[back[0] + 1]} follows frame {frame[back[0]]}; expected increasing "
            "frames, one row each",
            source=source,
            line=int(back[0]) + 3,
            column="Frame",
        )
    time_ms = table["Time(MS)"].to_numpy()
    if len(frame) < 2:
        raise TrackDataError("one frame only; expected a scenario", source=source)
    dt_ms = float(np.median(np.diff(time_ms) / step))
    if not dt_ms > 0:
        raise TrackDataError("Time(MS) does not increase", source=source, column="Time(MS)")
    off = np.flatnonzero(np.abs(np.diff(time_ms) - step * dt_ms) > 0.05 * dt_ms)
    if off.size:
        raise TrackDataError(
            f"Time(MS) jumps by {np.diff(time_ms)[off[0]]:.3f} ms for {step[off[0]]} frame(s); "
            f"expected {dt_ms:.3f} ms per frame",
            source=source,
            line=int(off[0]) + 3,
            column="Time(MS)",
        )
    fps = 1000.0 / dt_ms
    # Time(MS) is printed to a few digits (16.666666 ms): 59.9999 Hz is 60 Hz.
    return frame, float(round(fps)) if abs(fps - round(fps)) < 1e-3 * fps else fps


def artefact_trim(x: np.ndarray, y: np.ndarray, fps: float) -> tuple[int, int]:
    """Frames to drop at the start and at the end of one track (module docstring).

    Parameters
    ----------
    x, y : ndarray of shape (n,)
        Centre positions of consecutive frames [m].
    fps : float
        Frame rate [Hz].

    Returns
    -------
    (n_start, n_end) : tuple of int
        Frames dropped at the start and at the end (their sum may reach ``n``).
    """
    n = len(x)
    k = max(2, int(round(ARTEFACT_BASE_S * fps)))
    half = k // 2
    if n <= 2 * k:
        return n, 0
    speed = np.full(n, np.nan)
    speed[half : n - (k - half)] = np.hypot(x[k:] - x[:-k], y[k:] - y[:-k]) * fps / k
    accel = np.full(n, np.nan)
    accel[half : n - (k - half)] = (speed[k:] - speed[:-k]) * fps / k
    wild = np.abs(np.nan_to_num(accel)) > ARTEFACT_ACCEL_MPS2
    margin = int(round(ARTEFACT_MARGIN_S * fps))
    head = np.flatnonzero(wild[: int(round(SPAWN_WINDOW_S * fps))])
    n_start = int(head[-1]) + 1 + margin if head.size else 0
    tail_from = max(0, n - int(round(STOP_WINDOW_S * fps)))
    tail = np.flatnonzero(wild[tail_from:])
    n_end = n - (tail_from + int(tail[0])) + margin if tail.size else 0
    return min(n, n_start), min(n, n_end)


def _present(table: pd.DataFrame, group: str, source: str) -> np.ndarray:
    """Frames in which a vehicle is recorded; a half-filled group of cells is an error."""
    cols = [f"{group}_{f}" for f in _NUMERIC_FIELDS]
    v = table[cols].to_numpy()
    empty = np.isnan(v)
    half = empty.any(axis=1) & ~empty.all(axis=1)
    if half.any():
        row = int(np.flatnonzero(half)[0])
        col = cols[int(np.flatnonzero(empty[row])[0])]
        raise TrackDataError(
            f"{group} has some cells empty and others filled in this frame; expected all "
            "(present) or none (absent)",
            source=source,
            line=row + 2,
            column=col,
        )
    full = ~empty.any(axis=1)
    with np.errstate(invalid="ignore"):
        zero = ((v[:, 2] == 0) & (v[:, 3] == 0)) | (v[:, 0] <= 0)
    return full & ~zero


def read_risee(path: str | Path, *, map_path: str | Path | None = None) -> list[Tracks]:
    """Read one RISEE scenario file into canonical tracks (one :class:`Tracks`, the scenario).

    Parameters
    ----------
    path : str or Path
        ``scenario_NNN.csv``.
    map_path : str or Path, optional
        The site's OpenDRIVE map; by default ``map.xodr`` beside the file or one level up.

    Returns
    -------
    list of Tracks
        One site, ``location`` the file's stem; ``meta`` holds the ego id, the vehicles'
        types, the frames trimmed at each track's ends and the vehicles left out.
    """
    from analysis.readers.opendrive import load_lane_frame

    path = Path(path)
    source = str(path)
    table, _, groups = _read_table(path)
    frame, fps = _frames_and_fps(table, source)
    lane_frame = load_lane_frame(map_path if map_path is not None else find_map(path))
    parts = []
    types: dict[int, str] = {}
    trimmed: dict[int, tuple[int, int]] = {}
    left_out: dict[int, str] = {}
    for group in groups:
        vid = EGO_ID if group == "Ego" else int(group.split("_")[1])
        if group == "Ego":
            rows = np.arange(len(table))
        else:
            rows = np.flatnonzero(_present(table, group, source))
        if rows.size == 0:
            continue
        rows, trimmed[vid] = _trim_artefacts(table, group, rows, fps)
        if len(rows) < MIN_TRACK_S * fps:
            left_out[vid] = f"{len(rows)} frames after trimming simulator artefacts"
            continue
        types[vid] = str(table[f"{group}_Type"].iloc[rows[0]])
        parts.append(_vehicle_rows(table, group, vid, rows, frame[rows], fps, lane_frame, source))
    if not parts or EGO_ID in left_out:
        raise TrackDataError(
            "the ego's track is shorter than 1 s once simulator artefacts are trimmed",
            source=source,
        )
    meta = {
        "format": "risee",
        "ego_id": EGO_ID,
        "types": types,
        "trimmed_frames": trimmed,
        "left_out": left_out,
        "map": lane_frame.source,
        "map_roads": lane_frame.roads,
    }
    return [
        from_frame(
            pd.concat(parts, ignore_index=True),
            fps=fps,
            source=source,
            location=path.name.removesuffix(".csv"),
            meta=meta,
        )
    ]


def _trim_artefacts(
    table: pd.DataFrame, group: str, rows: np.ndarray, fps: float
) -> tuple[np.ndarray, tuple[int, int]]:
    """``rows`` without the simulator artefacts at the track's ends, and how many frames were
    trimmed at (start, end)."""
    cx = table[f"{group}_PosX(M)"].to_numpy()[rows]
    cy = table[f"{group}_PosY(M)"].to_numpy()[rows]
    n_start, n_end = artefact_trim(cx, cy, fps)
    return rows[n_start : len(rows) - n_end], (n_start, n_end)


def _vehicle_rows(
    table: pd.DataFrame,
    group: str,
    vid: int,
    rows: np.ndarray,
    frame: np.ndarray,
    fps: float,
    lane_frame: LaneFrame,
    source: str,
) -> pd.DataFrame:
    """One vehicle's canonical rows: front bumper along the road, lane, lateral position,
    speed and acceleration (recorded for the ego, from the positions for the others)."""
    cx = table[f"{group}_PosX(M)"].to_numpy()[rows]
    cy = table[f"{group}_PosY(M)"].to_numpy()[rows]
    length = table[f"{group}_SizeX(M)"].to_numpy()[rows]
    width = table[f"{group}_SizeY(M)"].to_numpy()[rows]
    yaw = table[f"{group}_RotZ(R)"].to_numpy()[rows]
    s_front, _ = lane_frame.project(*centre_to_front(cx, cy, length, yaw))
    _, lane, y_road, inside = lane_frame.road_coordinates(cx, cy)
    if not inside.all():
        _check_on_map(lane_frame, cx, cy, rows, group, source)
    if group == "Ego":
        speed = table["Ego_Speed(M/S)"].to_numpy()[rows]
        accel_col = "Ego_LinearAccelerationX(M/S2)"
        accel = (
            np.nan_to_num(table[accel_col].to_numpy()[rows])
            if accel_col in table
            else np.zeros(len(rows))
        )
    else:
        speed = np.hypot(np.gradient(cx), np.gradient(cy)) * fps
        accel = np.zeros(len(rows))
    return pd.DataFrame(
        {
            "vehicle_id": vid,
            "frame": frame,
            "x": s_front,
            "y": y_road,
            "speed": speed,
            "accel": accel,
            "lane": lane,
            "length": length,
            "width": width,
            "preceding": 0,
            "following": 0,
        }
    )


def _check_on_map(
    lane_frame: LaneFrame,
    cx: np.ndarray,
    cy: np.ndarray,
    rows: np.ndarray,
    group: str,
    source: str,
) -> None:
    """Refuse a vehicle mostly far outside the map's driving lanes (the wrong map)."""
    s_c, t_c = lane_frame.project(cx, cy)
    inner, outer = lane_frame.boundaries(s_c)
    gap = np.maximum(outer[-1] - t_c, t_c - inner[0])
    far = gap > OFF_MAP_M
    if far.mean() > OFF_MAP_SHARE:
        line = int(rows[np.flatnonzero(far)[0]]) + 2
        raise TrackDataError(
            f"{group} is more than {OFF_MAP_M:g} m outside the driving lanes of "
            f"{lane_frame.source} in {far.mean():.0%} of its frames; is this the "
            "site's map?",
            source=source,
            line=line,
            column=f"{group}_PosY(M)",
        )
