"""Writing and reading simulated traffic files: NGSIM tracks plus a per-vehicle types table.

``FILE.txt.gz`` holds the tracks in the NGSIM 18-column layout in feet (written by
:func:`analysis.readers.ngsim.write_ngsim_txt`, read back by :func:`analysis.readers.read_tracks`);
``FILE.types.csv`` beside it holds, per vehicle, the driver type and its SUMO parameters, and
``FILE.meta.json`` how it was made: the SUMO release and the settings. Nothing here imports SUMO:
the committed sample is read on machines without it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.readers.ngsim import write_ngsim_txt
from analysis.tracks import TrackDataError, Tracks

__all__ = [
    "SAMPLE_MINUTES",
    "SAMPLE_SEED",
    "SAMPLE_TRAFFIC",
    "SAMPLE_TRAFFIC_META",
    "SAMPLE_TRAFFIC_TYPES",
    "meta_path",
    "read_driver_types",
    "read_traffic_meta",
    "types_path",
    "write_traffic",
]

_DATA = Path(__file__).resolve().parents[1] / "data"
#: The committed sample; ``docs/sample_traffic.md`` gives the command that regenerates it.
SAMPLE_TRAFFIC = _DATA / "sample_traffic.txt.gz"
#: Its driver types.
SAMPLE_TRAFFIC_TYPES = _DATA / "sample_traffic.types.csv"
#: How it was made: the SUMO release and the settings (:func:`read_traffic_meta`).
SAMPLE_TRAFFIC_META = _DATA / "sample_traffic.meta.json"
#: How it was made: ``tdbm simulate-traffic --out FILE --minutes 8 --seed 0``, defaults otherwise.
SAMPLE_MINUTES = 8.0
SAMPLE_SEED = 0


def types_path(tracks_path: str | Path) -> Path:
    """``FILE.types.csv`` for ``FILE.txt.gz`` / ``FILE.txt`` / ``FILE.gz`` / ``FILE``."""
    p = Path(tracks_path)
    name = p.name
    for suffix in (".txt.gz", ".txt", ".gz"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    return p.with_name(name + ".types.csv")


def meta_path(tracks_path: str | Path) -> Path:
    """``FILE.meta.json`` for ``FILE.txt.gz`` (the same stems as :func:`types_path`)."""
    tpath = types_path(tracks_path)
    return tpath.with_name(tpath.name.removesuffix(".types.csv") + ".meta.json")


def write_traffic(
    tracks: Tracks,
    vehicles: pd.DataFrame,
    path: str | Path,
    *,
    meta: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write tracks as NGSIM text (``.gz`` compresses) and the types table beside it.

    ``meta`` (JSON-ready: ``sumo_release`` and the settings that made the traffic) goes to
    ``FILE.meta.json``; sorted keys and no time stamp, so one seed gives identical files.

    Returns
    -------
    (tracks_path, types_path)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_ngsim_txt(tracks, path)
    tpath = types_path(path)
    vehicles.sort_values("vehicle_id").to_csv(
        tpath, index=False, float_format="%.6g", lineterminator="\n"
    )
    if meta is not None:
        meta_path(path).write_text(json.dumps(dict(meta), indent=1, sort_keys=True) + "\n")
    return path, tpath


def read_traffic_meta(tracks_path: str | Path) -> dict[str, Any]:
    """``FILE.meta.json`` of a traffic file, or ``{}`` when it has none (older files).

    Raises
    ------
    TrackDataError
        If the file is there but is not a JSON object.
    """
    p = meta_path(tracks_path)
    if not p.is_file():
        return {}
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrackDataError(f"not JSON: {exc}", source=str(p)) from None
    if not isinstance(doc, dict):
        raise TrackDataError("not a JSON object", source=str(p))
    return doc


def read_driver_types(path: str | Path) -> pd.DataFrame:
    """Read a ``.types.csv``: one row per vehicle with ``vehicle_id`` and ``driver_type``.

    Raises
    ------
    TrackDataError
        If the file is missing, lacks those columns, or repeats a vehicle id.
    """
    path = Path(path)
    if not path.is_file():
        raise TrackDataError("no such driver-types file", source=str(path))
    df = pd.read_csv(path)
    for col in ("vehicle_id", "driver_type"):
        if col not in df.columns:
            raise TrackDataError(f"missing column; expected {col!r}", source=str(path), column=col)
    dup = df["vehicle_id"].duplicated()
    if dup.any():
        line = int(dup.to_numpy().nonzero()[0][0]) + 2  # +1 header, +1 one-based
        raise TrackDataError(
            f"vehicle_id {df['vehicle_id'][dup].iloc[0]} appears twice; expected one row each",
            source=str(path),
            line=line,
            column="vehicle_id",
        )
    return df
