"""Shared plumbing for text readers: opening (plain or gzip), fast parsing, precise diagnostics.

The fast path hands the whole file to a C parser: pyarrow's multi-threaded CSV reader when the
fields are separated by single spaces (the layout :func:`~analysis.readers.ngsim.write_ngsim_txt`
writes) or by one other character, else pandas' C parser in its whitespace mode (runs of
spaces, as in the official NGSIM files). Only when that fails, or when the parsed table has
holes, does :func:`diagnose_numeric` re-read the file line by line to say exactly which line and
column is wrong: error paths may be slow, the common path may not.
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
    # Line by line from the bytes, so an undecodable byte is pinned to its own line.
    for lineno, raw in enumerate(_read_bytes(path).splitlines(), start=1):
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            return TrackDataError(
                "not UTF-8 text; expected numeric rows", source=str(path), line=lineno
            )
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
                # float() takes "1_000"; the C parsers, rightly, do not
                ok = np.isfinite(float(value)) and "_" not in value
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
    # Most files list rows by (vehicle, frame) already: that proves the rule in O(n).
    same = vehicle_id[1:] == vehicle_id[:-1]
    if ((vehicle_id[1:] > vehicle_id[:-1]) | (same & (frame[1:] > frame[:-1]))).all():
        return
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


def _single_spaced(head: str) -> bool:
    """Whether a file's head uses exactly one space between fields (our writer's layout)."""
    lines = [ln for ln in head.splitlines()[:-1] if ln.strip()]
    return bool(lines) and all(
        ln == ln.strip() and "  " not in ln and "\t" not in ln for ln in lines
    )


def _read_bytes(path: Path) -> bytes:
    """The whole file, decompressed when ``.gz``; read errors name the path."""
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rb") as fh:
                return fh.read()
        return path.read_bytes()
    except (OSError, EOFError) as exc:
        raise TrackDataError(
            f"cannot read the file ({exc.__class__.__name__}: {exc}); expected trajectory rows",
            source=str(path),
        ) from None


def _parse_arrow(
    path: Path, columns: Sequence[str], delimiter: str, header: bool
) -> dict[str, list[np.ndarray]] | None:
    """pyarrow's CSV reader (threads, one delimiter character); None when it refuses the text.

    Every field must be a number: no null markers, so an empty field (two delimiters in a
    row, a leading or trailing one) is refused rather than read as a hole. A plain file is
    memory-mapped rather than copied. Each column comes back as the reader's chunks (views,
    no copy).
    """
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    try:
        source = (
            pa.py_buffer(_read_bytes(path)) if path.suffix == ".gz" else pa.memory_map(str(path))
        )
    except OSError as exc:
        raise TrackDataError(f"cannot read the file ({exc})", source=str(path)) from None
    try:
        table = pa_csv.read_csv(
            source,
            read_options=pa_csv.ReadOptions(
                column_names=list(columns), skip_rows=1 if header else 0, use_threads=True
            ),
            parse_options=pa_csv.ParseOptions(delimiter=delimiter, ignore_empty_lines=True),
            convert_options=pa_csv.ConvertOptions(
                column_types=dict.fromkeys(columns, pa.float64()),
                null_values=[],
                strings_can_be_null=False,
            ),
        )
    except (pa.ArrowInvalid, ValueError):
        return None
    return {name: [c.to_numpy() for c in table.column(name).chunks] for name in columns}


def _parse_pandas(
    data: bytes, columns: Sequence[str], sep: str, header: bool
) -> dict[str, list[np.ndarray]] | None:
    r"""pandas' C parser (``sep=r"\s+"`` is its whitespace mode, not a regex); None on failure."""
    try:
        df = pd.read_csv(
            io.BytesIO(data),
            sep=sep,
            header=None,
            skiprows=1 if header else 0,
            names=list(columns),
            dtype=np.float64,
            engine="c",
            skip_blank_lines=True,
        )
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
        return None
    return {name: [df[name].to_numpy()] for name in columns}


def parse_numeric(
    path: Path,
    *,
    columns: Sequence[str],
    sep: str | None,
    header: bool,
    keep: Sequence[str] | None = None,
) -> dict[str, np.ndarray]:
    """Parse a numeric table quickly; on any defect raise a precise :class:`TrackDataError`.

    Parameters
    ----------
    path : Path
        Plain or ``.gz`` text file.
    columns : sequence of str
        Column names, in file order; every field must be a finite number.
    sep : str or None
        Field separator; None means runs of whitespace.
    header : bool
        Whether the first line is a header (skipped).
    keep : sequence of str, optional
        The columns to return (default all); the others are checked all the same.

    Returns
    -------
    dict of str to ndarray of float64, shape (n_rows,)
        One array per kept column, rows in file order (blank lines skipped).

    Notes
    -----
    A single-character separator, or a file whose head is single-spaced, goes to pyarrow's
    reader (about three times faster than pandas' whitespace mode on two cores); a file that
    surprises it later (a double space, a tab) falls back to pandas' whitespace mode, and a
    file neither accepts to :func:`diagnose_numeric`, which names the line and column.
    """
    first_data_line = 2 if header else 1
    parsed = None
    if sep is not None or _single_spaced(read_head(path)):
        parsed = _parse_arrow(path, columns, sep or " ", header)
    if parsed is None and sep is None:
        parsed = _parse_pandas(_read_bytes(path), columns, r"\s+", header)
    if parsed is not None:
        if sum(len(chunk) for chunk in parsed[columns[0]]) == 0:
            raise TrackDataError(
                "the file has no data rows; expected trajectory rows", source=str(path)
            )
        if all(np.isfinite(chunk).all() for chunks in parsed.values() for chunk in chunks):
            return {
                name: parsed[name][0] if len(parsed[name]) == 1 else np.concatenate(parsed[name])
                for name in (columns if keep is None else keep)
            }
    raise diagnose_numeric(path, columns=columns, sep=sep, first_data_line=first_data_line)
