"""Shared plumbing for text readers: opening (plain or gzip), fast parsing, precise diagnostics.

The fast path hands the whole file to pandas' C parser. Only when that fails, or when the parsed
table has holes, does :func:`diagnose_numeric` re-read the file line by line to say exactly which
line and column is wrong: error paths may be slow, the common path may not.
"""

from __future__ import annotations

import gzip
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.tracks import TrackDataError

__all__ = ["check_frame_order", "diagnose_numeric", "open_text", "parse_numeric", "read_head"]


def open_text(path: Path) -> io.TextIOBase:
    """Open a text file, transparently decompressing ``.gz``; errors name the path."""
    try:
        if path.suffix == ".gz":
            return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", errors="strict")
        return open(path, encoding="utf-8", errors="strict")  # noqa: SIM115 (caller closes)
    except OSError as exc:
        raise TrackDataError(
            f"cannot open file ({exc.strerror or exc})", source=str(path)
        ) from None


def read_head(path: Path, n_bytes: int = 4096) -> str:
    """The first few kilobytes of a file as text (for format sniffing)."""
    with open_text(path) as fh:
        try:
            return fh.read(n_bytes)
        except (UnicodeDecodeError, OSError, EOFError) as exc:
            raise TrackDataError(
                f"not a readable text file ({exc.__class__.__name__}); expected trajectory rows",
                source=str(path),
            ) from None


def diagnose_numeric(
    path: Path,
    *,
    columns: Sequence[str],
    sep: str | None,
    first_data_line: int,
    numeric: frozenset[str] | None = None,
) -> TrackDataError:
    """Find the first line whose fields are not ``len(columns)`` numbers, and describe it.

    Parameters
    ----------
    path : Path
        The file that failed to parse.
    columns : sequence of str
        Expected column names, in file order.
    sep : str or None
        Field separator; None splits on runs of whitespace.
    first_data_line : int
        1-based number of the first data line (2 when there is a header).
    numeric : frozenset of str, optional
        The columns that must hold numbers (default: all of them).
    """
    with open_text(path) as fh:
        for lineno, line in enumerate(fh, start=1):
            if lineno < first_data_line or not line.strip():
                continue
            fields = line.strip().split(sep) if sep else line.split()
            if len(fields) != len(columns):
                what = "missing" if len(fields) < len(columns) else "extra"
                return TrackDataError(
                    f"{len(fields)} fields ({what} columns); expected {len(columns)}: "
                    f"{', '.join(columns)}",
                    source=str(path),
                    line=lineno,
                )
            for name, value in zip(columns, fields, strict=True):
                if numeric is not None and name not in numeric:
                    continue
                try:
                    ok = np.isfinite(float(value))
                except ValueError:
                    ok = False
                if not ok:
                    return TrackDataError(
                        f"{value.strip()!r} is not a finite number; expected a number",
                        source=str(path),
                        line=lineno,
                        column=name,
                    )
    return TrackDataError("could not parse the file; expected numeric rows", source=str(path))


def check_frame_order(
    vehicle_id: np.ndarray, frame: np.ndarray, *, source: str, first_data_line: int
) -> None:
    """Reject duplicated (vehicle, frame) rows and frames going backwards, in file order.

    Rows of one vehicle need not be contiguous in the file, but in the order they appear each
    frame must be larger than the one before.
    """
    order = np.argsort(vehicle_id, kind="stable")
    v, f = vehicle_id[order], frame[order]
    same = v[1:] == v[:-1]
    step = f[1:] - f[:-1]
    bad = np.flatnonzero(same & (step <= 0))
    if bad.size == 0:
        return
    i = int(bad[0]) + 1
    line = int(order[i]) + first_data_line
    prev_line = int(order[i - 1]) + first_data_line
    if step[i - 1] == 0:
        msg = (
            f"duplicated (vehicle_id, frame) = ({v[i]}, {f[i]}), also on line {prev_line}; "
            "expected one row per vehicle per frame"
        )
    else:
        msg = (
            f"frame {f[i]} of vehicle {v[i]} goes backwards after frame {f[i - 1]} on line "
            f"{prev_line}; expected increasing frames"
        )
    raise TrackDataError(msg, source=source, line=line, column="frame")


def _single_spaced(path: Path) -> bool:
    """Whether the file's head uses exactly one space between fields (our writer's layout)."""
    head = read_head(path)
    lines = [ln for ln in head.splitlines()[:-1] if ln.strip()]
    return bool(lines) and all(
        ln == ln.strip() and "  " not in ln and "\t" not in ln for ln in lines
    )


def parse_numeric(
    path: Path,
    *,
    columns: Sequence[str],
    sep: str | None,
    header: bool,
) -> pd.DataFrame:
    """Parse a numeric table quickly; on any defect raise a precise :class:`TrackDataError`.

    ``sep=None`` means runs of whitespace. pandas parses a single-space separator about four
    times faster than a whitespace regex, so that is tried first when the file's head is
    single-spaced; any surprise later in the file falls back to the general parse.
    """
    first_data_line = 2 if header else 1
    attempts = [sep] if sep is not None else ([" ", r"\s+"] if _single_spaced(path) else [r"\s+"])
    for attempt in attempts:
        try:
            with open_text(path) as fh:
                df = pd.read_csv(
                    fh,
                    sep=attempt,
                    header=None,
                    skiprows=1 if header else 0,
                    names=list(columns),
                    dtype=np.float64,
                    engine="c",
                    skip_blank_lines=True,
                )
        except (ValueError, pd.errors.ParserError, UnicodeDecodeError, EOFError, OSError):
            continue
        if len(df) and np.isfinite(df.to_numpy()).all():
            return df
        if len(df) == 0:
            raise TrackDataError(
                "the file has no data rows; expected trajectory rows", source=str(path)
            )
    raise diagnose_numeric(path, columns=columns, sep=sep, first_data_line=first_data_line)
