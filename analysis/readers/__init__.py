"""Readers of vehicle tracks into the canonical table (:mod:`analysis.tracks`).

================  ==========================================================================
format            files
================  ==========================================================================
``ngsim``         NGSIM original whitespace ``.txt`` (18 columns) or CSV export (header)
``highd``         highD ``XX_tracks.csv`` (+ ``XX_tracksMeta.csv``, ``XX_recordingMeta.csv``)
``sumo``          SUMO floating-car-data XML (``--fcd-output``)
``risee``         RISEE ``scenario_NNN.csv`` with the site's ``map.xodr`` (OpenDRIVE)
================  ==========================================================================

``format="auto"`` sniffs the format from the file name and its first bytes. Every reader
returns a list of :class:`~analysis.tracks.Tracks`, one per site, and raises
:class:`~analysis.tracks.TrackDataError` naming the file, line and column on bad input.
"""

from __future__ import annotations

from pathlib import Path

from analysis.readers._text import read_head
from analysis.tracks import TrackDataError, Tracks

__all__ = ["FORMATS", "read_tracks", "sniff_format"]

FORMATS = ("auto", "ngsim", "highd", "sumo", "risee")


def sniff_format(path: Path) -> str:
    """Guess a file's format: ``"ngsim-txt"``, ``"ngsim-csv"``, ``"highd"``, ``"sumo"`` or
    ``"risee"``."""
    head = read_head(path)
    if not head.strip():
        raise TrackDataError("the file is empty; expected trajectory rows", source=str(path))
    first = head.lstrip().splitlines()[0]
    if first.startswith("<"):
        return "sumo"
    if "," in first:
        from analysis.readers.risee import is_risee_header

        if is_risee_header(first):
            return "risee"
        lowered = first.lower()
        if "xvelocity" in lowered and "laneid" in lowered:
            return "highd"
        if "vehicle_id" in lowered:
            return "ngsim-csv"
        raise TrackDataError(
            "unrecognised CSV header; expected NGSIM (Vehicle_ID, Frame_ID, ...), highD "
            "(frame, id, x, y, ..., laneId) or RISEE (Frame, Time(MS), Ego_Type, ...)",
            source=str(path),
            line=1,
        )
    return "ngsim-txt"


def read_tracks(path: str | Path, *, format: str = "auto") -> list[Tracks]:  # noqa: A002
    """Read one trajectory file into canonical tracks, one :class:`Tracks` per site.

    Parameters
    ----------
    path : str or Path
        The file (``.gz`` accepted for NGSIM text).
    format : {"auto", "ngsim", "highd", "sumo", "risee"}
        The file's format; ``"auto"`` sniffs it. RISEE files find their ``map.xodr`` beside
        them or one folder up (:func:`analysis.readers.risee.read_risee` takes another).
    """
    path = Path(path)
    if format not in FORMATS:
        raise TrackDataError(f"`format` must be one of {FORMATS}; got {format!r}", source=str(path))
    if not path.exists():
        raise TrackDataError("no such file", source=str(path))
    if not path.is_file():
        raise TrackDataError("not a regular file", source=str(path))
    kind = sniff_format(path)
    if format == "ngsim" and kind not in ("ngsim-txt", "ngsim-csv"):
        raise TrackDataError(f"looks like {kind}, not NGSIM", source=str(path))
    if format in ("highd", "sumo", "risee") and kind != format:
        raise TrackDataError(f"looks like {kind}, not {format}", source=str(path))
    if kind == "ngsim-txt":
        from analysis.readers.ngsim import read_ngsim_txt

        return read_ngsim_txt(path)
    if kind == "ngsim-csv":
        from analysis.readers.ngsim import read_ngsim_csv

        return read_ngsim_csv(path)
    if kind == "highd":
        from analysis.readers.highd import read_highd

        return read_highd(path)
    if kind == "risee":
        from analysis.readers.risee import read_risee

        return read_risee(path)
    from analysis.readers.sumo_fcd import read_sumo_fcd

    return read_sumo_fcd(path)
