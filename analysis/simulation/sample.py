"""Writing and reading simulated traffic files: NGSIM tracks plus a per-vehicle types table.

``FILE.txt.gz`` holds the tracks in the NGSIM 18-column layout in feet (written by
:func:`analysis.readers.ngsim.write_ngsim_txt`, read back by :func:`analysis.readers.read_tracks`);
``FILE.types.csv`` beside it holds, per vehicle, the driver type and its SUMO parameters. Nothing
here imports SUMO: the committed sample is read on machines without it.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from analysis.readers.ngsim import write_ngsim_txt
from analysis.tracks import TrackDataError, Tracks

__all__ = [
    "SAMPLE_MINUTES",
    "SAMPLE_SEED",
    "SAMPLE_SUMO_VERSION",
    "SAMPLE_TRAFFIC",
    "SAMPLE_TRAFFIC_TYPES",
    "read_driver_types",
    "types_path",
    "write_traffic",
]

_DATA = Path(__file__).resolve().parents[1] / "data"
#: The committed sample; ``docs/sample_traffic.md`` gives the command that regenerates it.
SAMPLE_TRAFFIC = _DATA / "sample_traffic.txt.gz"
#: Its driver types.
SAMPLE_TRAFFIC_TYPES = _DATA / "sample_traffic.types.csv"
#: The SUMO release that wrote the committed sample (other releases may move cars differently).
SAMPLE_SUMO_VERSION = "1.28.0"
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


def write_traffic(tracks: Tracks, vehicles: pd.DataFrame, path: str | Path) -> tuple[Path, Path]:
    """Write tracks as NGSIM text (``.gz`` compresses) and the types table beside it.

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
    return path, tpath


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
