"""NGSIM trajectories: the original whitespace ``.txt`` (18 columns) and the CSV export.

NGSIM is in US customary units; this module converts once, here, to the canonical SI road frame
(:mod:`analysis.tracks`): ``x = Local_Y`` and ``y = Local_X`` (front centre of the vehicle), feet
to metres, ft/s to m/s. Recordings are 10 Hz.
"""

from __future__ import annotations

import gzip
import io
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.readers._text import (
    check_frame_order,
    diagnose_numeric,
    open_text,
    parse_numeric,
)
from analysis.tracks import TrackDataError, Tracks, from_frame

__all__ = [
    "FT",
    "NGSIM_COLUMNS",
    "NGSIM_FPS",
    "read_ngsim_csv",
    "read_ngsim_txt",
    "write_ngsim_txt",
]

#: One foot [m].
FT = 0.3048
#: NGSIM's frame rate [Hz].
NGSIM_FPS = 10.0

#: The 18 columns of the original NGSIM ``.txt`` files, in order.
NGSIM_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)

# The NGSIM columns the canonical table needs.
_NEEDED = (
    "Vehicle_ID",
    "Frame_ID",
    "Local_X",
    "Local_Y",
    "v_Length",
    "v_Width",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
)
# Columns the data.transportation.gov CSV export adds; accepted and ignored (except Location).
_CSV_EXTRAS = ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Location")


def _to_canonical(df: Mapping[str, np.ndarray] | pd.DataFrame) -> dict[str, np.ndarray]:
    """Map NGSIM columns (feet) to the canonical columns (metres)."""

    def col(name: str, dtype: type) -> np.ndarray:
        return np.asarray(df[name], dtype=dtype)

    return {
        "vehicle_id": col("Vehicle_ID", np.int64),
        "frame": col("Frame_ID", np.int64),
        "x": col("Local_Y", np.float64) * FT,
        "y": col("Local_X", np.float64) * FT,
        "speed": col("v_Vel", np.float64) * FT,
        "accel": col("v_Acc", np.float64) * FT,
        "lane": col("Lane_ID", np.int64),
        "length": col("v_Length", np.float64) * FT,
        "width": col("v_Width", np.float64) * FT,
        "preceding": col("Preceding", np.int64),
        "following": col("Following", np.int64),
    }


def _check_integers(
    df: Mapping[str, np.ndarray] | pd.DataFrame,
    columns: tuple[str, ...],
    *,
    source: str,
    first_data_line: int,
) -> None:
    for name in columns:
        values = np.asarray(df[name])
        bad = np.flatnonzero(values != np.round(values))
        if bad.size:
            raise TrackDataError(
                f"{values[bad[0]]} is not a whole number; expected an integer id",
                source=source,
                line=int(bad[0]) + first_data_line,
                column=name,
            )


def read_ngsim_txt(path: str | Path) -> list[Tracks]:
    """Read an original NGSIM whitespace file (18 columns, no header; ``.gz`` allowed).

    Returns
    -------
    list of Tracks
        One site (NGSIM ``.txt`` files hold one location each).
    """
    path = Path(path)
    df = parse_numeric(path, columns=NGSIM_COLUMNS, sep=None, header=False, keep=_NEEDED)
    _check_integers(
        df,
        ("Vehicle_ID", "Frame_ID", "Lane_ID", "Preceding", "Following"),
        source=str(path),
        first_data_line=1,
    )
    canon = _to_canonical(df)
    check_frame_order(
        canon["vehicle_id"],
        canon["frame"],
        source=str(path),
        first_data_line=1,
    )
    return [from_frame(canon, fps=NGSIM_FPS, source=str(path))]


def _csv_header(path: Path) -> list[str]:
    with open_text(path) as fh:
        first = fh.readline()
    if not first.strip():
        raise TrackDataError("the file is empty; expected an NGSIM CSV header", source=str(path))
    return [c.strip() for c in first.rstrip("\r\n").split(",")]


def read_ngsim_csv(path: str | Path) -> list[Tracks]:
    """Read an NGSIM CSV export (header row; extra export columns such as ``Location``).

    A ``Location`` column may hold several sites in one file; each becomes its own
    :class:`Tracks`, so vehicles of two sites are never mixed.
    """
    path = Path(path)
    header = _csv_header(path)
    by_lower = {c.lower(): c for c in header}
    known = {c.lower() for c in NGSIM_COLUMNS} | {c.lower() for c in _CSV_EXTRAS}
    missing = [c for c in _NEEDED if c.lower() not in by_lower]
    if missing:
        raise TrackDataError(
            f"missing column(s) {missing}; expected the NGSIM columns {list(NGSIM_COLUMNS)}",
            source=str(path),
            line=1,
        )
    unknown = [c for c in header if c.lower() not in known]
    if unknown:
        raise TrackDataError(
            f"unexpected column(s) {unknown}; expected NGSIM columns {list(NGSIM_COLUMNS)} "
            f"and export columns {list(_CSV_EXTRAS)}",
            source=str(path),
            line=1,
        )
    location_col = by_lower.get("location")
    usecols = [by_lower[c.lower()] for c in _NEEDED]
    numeric = frozenset(usecols)
    try:
        with open_text(path) as fh:
            raw = pd.read_csv(
                fh,
                usecols=usecols + ([location_col] if location_col else []),
                dtype={
                    **{c: np.float64 for c in usecols},
                    **({location_col: str} if location_col else {}),
                },
                engine="c",
            )
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError, EOFError, OSError):
        raise diagnose_numeric(
            path, columns=header, sep=",", first_data_line=2, numeric=numeric
        ) from None
    if len(raw) == 0:
        raise TrackDataError(
            "the file has no data rows; expected trajectory rows", source=str(path)
        )
    if not np.isfinite(raw[usecols].to_numpy()).all():
        raise diagnose_numeric(path, columns=header, sep=",", first_data_line=2, numeric=numeric)
    raw = raw.rename(columns={by_lower[c.lower()]: c for c in _NEEDED})
    _check_integers(
        raw,
        ("Vehicle_ID", "Frame_ID", "Lane_ID", "Preceding", "Following"),
        source=str(path),
        first_data_line=2,
    )
    canon = _to_canonical(raw)
    sites: list[tuple[str | None, np.ndarray]]
    if location_col:
        loc = raw[location_col].fillna("").to_numpy(dtype=str)
        sites = [(str(name), np.flatnonzero(loc == name)) for name in np.unique(loc)]
    else:
        sites = [(None, np.arange(len(canon["vehicle_id"])))]
    out = []
    for name, rows in sites:
        part = {column: values[rows] for column, values in canon.items()}
        check_frame_order(
            part["vehicle_id"],
            part["frame"],
            source=str(path) if name is None else f"{path} (Location {name})",
            first_data_line=2,
        )
        out.append(from_frame(part, fps=NGSIM_FPS, source=str(path), location=name))
    return out


def write_ngsim_txt(tracks: Tracks, path: str | Path) -> None:
    """Write tracks in the original NGSIM 18-column whitespace layout, in NGSIM units.

    ``Total_Frames`` is each vehicle's row count, ``Global_Time`` is ``frame / fps`` in ms,
    ``Global_X``/``Global_Y`` are 0 (no geodetic frame), ``v_Class`` is 2 (auto), and
    ``Space_Headway``/``Time_Headway`` are computed from the ``preceding`` vehicle where it is
    present in the same frame (else 0, as NGSIM does). A ``.gz`` path is gzip-compressed with a
    fixed timestamp so that equal tracks give byte-identical files.
    """
    path = Path(path)
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    frame = d["frame"].to_numpy()
    x_ft = d["x"].to_numpy() / FT
    speed_fts = d["speed"].to_numpy() / FT
    inverse = np.unique(vid, return_inverse=True)[1]
    total = np.bincount(inverse)[inverse]
    # Space headway: leader's front bumper minus own front bumper, as NGSIM defines it.
    key = pd.MultiIndex.from_arrays([vid, frame])
    lead_key = pd.MultiIndex.from_arrays([d["preceding"].to_numpy(), frame])
    pos = key.get_indexer(lead_key)
    present = (d["preceding"].to_numpy() != 0) & (pos >= 0)
    space = np.where(present, x_ft[np.where(pos >= 0, pos, 0)] - x_ft, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        time_hw = np.where(present & (speed_fts > 0), space / speed_fts, 0.0)
    table = pd.DataFrame(
        {
            "Vehicle_ID": vid,
            "Frame_ID": frame,
            "Total_Frames": total,
            "Global_Time": np.round(frame * 1000.0 / tracks.fps).astype(np.int64),
            "Local_X": d["y"].to_numpy() / FT,
            "Local_Y": x_ft,
            "Global_X": 0.0,
            "Global_Y": 0.0,
            "v_Length": d["length"].to_numpy() / FT,
            "v_Width": d["width"].to_numpy() / FT,
            "v_Class": 2,
            "v_Vel": speed_fts,
            "v_Acc": d["accel"].to_numpy() / FT,
            "Lane_ID": d["lane"].to_numpy(),
            "Preceding": d["preceding"].to_numpy(),
            "Following": d["following"].to_numpy(),
            "Space_Headway": space,
            "Time_Headway": time_hw,
        },
        columns=list(NGSIM_COLUMNS),
    )
    text = table.to_csv(
        sep=" ", header=False, index=False, float_format="%.3f", lineterminator="\n"
    )
    tmp = path.with_name(path.name + ".tmp")
    data = text.encode("ascii")
    if path.suffix == ".gz":
        buf = io.BytesIO()
        with gzip.GzipFile(filename="", mode="wb", fileobj=buf, mtime=0, compresslevel=9) as gz:
            gz.write(data)
        data = buf.getvalue()
    tmp.write_bytes(data)
    tmp.replace(path)
