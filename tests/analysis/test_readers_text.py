"""The NGSIM text parser: every layout reads to the same table, every defect names its place."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
from trackfactory import lane_centre, make_tracks, vehicle

from analysis.readers import _text, read_tracks
from analysis.readers.ngsim import NGSIM_COLUMNS, write_ngsim_txt
from analysis.tracks import TrackDataError


@pytest.fixture
def single_spaced(tmp_path):
    """Two cars over 200 frames, as write_ngsim_txt writes them (one space between fields)."""
    f = np.arange(200)
    t = f / 10.0
    tracks = make_tracks(
        vehicle(1, f, x=5.0 + 25.0 * t, y=lane_centre(1) + 0.2 * np.sin(t), lane=1),
        vehicle(2, f + 3, x=40.0 + 21.0 * t, y=np.full(200, lane_centre(2)), lane=2),
    )
    path = tmp_path / "single.txt"
    write_ngsim_txt(tracks, path)
    return path


def _padded(text: str) -> str:
    """The official layout: every field right-aligned after a run of spaces."""
    return "".join(
        "".join(f"{field:>12}" for field in line.split()) + "\n" for line in text.splitlines()
    )


def _same_tracks(a, b) -> None:
    assert list(a.data.columns) == list(b.data.columns)
    for col in a.data.columns:
        np.testing.assert_array_equal(a.data[col].to_numpy(), b.data[col].to_numpy(), col)


def test_padded_layout_reads_to_the_same_tracks(single_spaced, tmp_path):
    padded = tmp_path / "padded.txt"
    padded.write_text(_padded(single_spaced.read_text()))
    (a,) = read_tracks(single_spaced)
    (b,) = read_tracks(padded)
    _same_tracks(a, b)


def test_layout_changing_after_the_head_falls_back_and_reads_the_same(single_spaced, tmp_path):
    lines = single_spaced.read_text().splitlines()
    # The head (first 4 kB) is single-spaced; the last rows are padded and tab-separated.
    mixed = (
        lines[:-5]
        + ["\t".join(ln.split()) for ln in lines[-5:-2]]
        + ["  " + ln.replace(" ", "   ") + "  " for ln in lines[-2:]]
    )
    assert len("\n".join(lines[:-5])) > 4096
    path = tmp_path / "mixed.txt"
    path.write_text("\n".join(mixed) + "\n\n")
    (a,) = read_tracks(single_spaced)
    (b,) = read_tracks(path)
    _same_tracks(a, b)


def test_single_spaced_file_never_reaches_the_whitespace_parser(single_spaced, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the slower whitespace parser was used")

    monkeypatch.setattr(_text, "_parse_pandas", refuse)
    (tracks,) = read_tracks(single_spaced)
    assert tracks.n_vehicles == 2


def test_gzip_reads_to_the_same_tracks(single_spaced, tmp_path):
    gz = tmp_path / "single.txt.gz"
    gz.write_bytes(gzip.compress(single_spaced.read_bytes()))
    _same_tracks(read_tracks(single_spaced)[0], read_tracks(gz)[0])


def _with_line(path, lineno: int, edit) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = edit(lines[lineno - 1])
    path.write_text("\n".join(lines) + "\n")


def _set_field(line: str, column: str, value: str) -> str:
    fields = line.split()
    fields[NGSIM_COLUMNS.index(column)] = value
    return " ".join(fields)


@pytest.mark.parametrize("padded", [False, True], ids=["single-spaced", "padded"])
@pytest.mark.parametrize(
    ("value", "what"),
    [
        ("nan", "'nan' is not a finite number"),
        ("inf", "'inf' is not a finite number"),
        ("1_000", "'1_000' is not a finite number"),
        ("12.5x", "'12.5x' is not a finite number"),
    ],
)
def test_bad_cell_names_file_line_and_column(single_spaced, tmp_path, padded, value, what):
    path = tmp_path / "bad.txt"
    path.write_text(_padded(single_spaced.read_text()) if padded else single_spaced.read_text())
    _with_line(path, 57, lambda ln: _set_field(ln, "Global_X", value))
    with pytest.raises(TrackDataError) as err:
        read_tracks(path)
    assert str(err.value).startswith(f"{path}, line 57, column 'Global_X': {what}")


def test_undecodable_byte_names_its_line(single_spaced, tmp_path):
    path = tmp_path / "latin1.txt"
    lines = single_spaced.read_bytes().splitlines(keepends=True)
    lines[299] = lines[299].replace(b" 0 ", b" \xe9 ", 1)  # past the head the format sniffer reads
    path.write_bytes(b"".join(lines))
    with pytest.raises(TrackDataError, match=r"line 300: not UTF-8 text"):
        read_tracks(path)


def test_truncated_gzip_is_a_clear_error(single_spaced, tmp_path):
    gz = tmp_path / "cut.txt.gz"
    gz.write_bytes(gzip.compress(single_spaced.read_bytes())[:-200])
    with pytest.raises(TrackDataError, match=r"cut\.txt\.gz: cannot read the file \(EOFError"):
        read_tracks(gz)
