"""Readers: round trips of every format, unit conversion, and each kind of bad input."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from trackfactory import lane_centre, make_tracks, vehicle
from typer.testing import CliRunner

from analysis.readers import read_tracks, sniff_format
from analysis.readers.ngsim import FT, NGSIM_COLUMNS, write_ngsim_txt
from analysis.tracks import TrackDataError
from app.cli import cli

FPS = 10.0


def sample_tracks():
    f = np.arange(50)
    t = f / FPS
    return make_tracks(
        vehicle(
            3,
            f,
            x=10.0 + 25.0 * t,
            y=lane_centre(2) + 0.3 * np.sin(t),
            lane=2,
            length=4.8,
            width=1.9,
        ),
        vehicle(
            8,
            f + 5,
            x=60.0 + 22.0 * t,
            y=np.full(f.size, lane_centre(2)),
            lane=2,
            length=12.0,
            width=2.5,
        ),
        vehicle(9, f, x=30.0 + 27.0 * t, y=np.full(f.size, lane_centre(1)), lane=1),
    )


@pytest.mark.parametrize("name", ["tracks.txt", "tracks.txt.gz"])
def test_ngsim_txt_round_trip(tmp_path, name):
    original = sample_tracks()
    path = tmp_path / name
    write_ngsim_txt(original, path)
    (back,) = read_tracks(path)
    a, b = original.data, back.data
    assert back.fps == 10.0 and back.location is None
    for col in ("vehicle_id", "frame", "lane"):
        assert (a[col].to_numpy() == b[col].to_numpy()).all()
    # Written with three decimals in feet: within half a thousandth of a foot.
    for col in ("x", "y", "speed", "length", "width"):
        np.testing.assert_allclose(b[col], a[col], atol=0.0005 * FT + 1e-12)


def test_ngsim_writer_is_byte_identical_for_equal_tracks(tmp_path):
    write_ngsim_txt(sample_tracks(), tmp_path / "a.txt.gz")
    write_ngsim_txt(sample_tracks(), tmp_path / "b.txt.gz")
    assert (tmp_path / "a.txt.gz").read_bytes() == (tmp_path / "b.txt.gz").read_bytes()


def test_ngsim_txt_converts_feet_to_metres(tmp_path):
    row = dict.fromkeys(NGSIM_COLUMNS, 0)
    row.update(
        Vehicle_ID=1,
        Frame_ID=1,
        Local_X=6.0,
        Local_Y=100.0,
        v_Length=15.0,
        v_Width=6.0,
        v_Vel=50.0,
        v_Acc=-2.0,
        Lane_ID=1,
    )
    path = tmp_path / "one.txt"
    path.write_text(" ".join(str(row[c]) for c in NGSIM_COLUMNS) + "\n")
    (tr,) = read_tracks(path)
    r = tr.data.iloc[0]
    assert r["x"] == pytest.approx(30.48)
    assert r["y"] == pytest.approx(1.8288)
    assert r["length"] == pytest.approx(4.572)
    assert r["width"] == pytest.approx(1.8288)
    assert r["speed"] == pytest.approx(15.24)
    assert r["accel"] == pytest.approx(-0.6096)


def _csv_export(tmp_path: Path, rows: list[dict]) -> Path:
    """An NGSIM CSV export: lower-case ``v_length``, zone columns and a Location column."""
    header = [
        "Vehicle_ID",
        "Frame_ID",
        "Total_Frames",
        "Global_Time",
        "Local_X",
        "Local_Y",
        "Global_X",
        "Global_Y",
        "v_length",
        "v_Width",
        "v_Class",
        "v_Vel",
        "v_Acc",
        "Lane_ID",
        "O_Zone",
        "D_Zone",
        "Int_ID",
        "Section_ID",
        "Direction",
        "Movement",
        "Preceding",
        "Following",
        "Space_Headway",
        "Time_Headway",
        "Location",
    ]
    table = pd.DataFrame([{**dict.fromkeys(header, 0), **r} for r in rows], columns=header)
    table["O_Zone"] = ""  # empty on freeways
    path = tmp_path / "export.csv"
    table.to_csv(path, index=False)
    return path


def test_ngsim_csv_keeps_locations_apart(tmp_path):
    rows = []
    for loc, speed in (("i-80", 40.0), ("us-101", 60.0)):
        for frame in range(1, 21):
            # The same vehicle id at both sites: they must never be merged.
            rows.append(
                dict(
                    Vehicle_ID=5,
                    Frame_ID=frame,
                    Local_X=6.0,
                    Local_Y=speed * frame / 10,
                    v_length=15.0,
                    v_Width=6.0,
                    v_Vel=speed,
                    Lane_ID=1,
                    Location=loc,
                )
            )
    sites = read_tracks(_csv_export(tmp_path, rows))
    assert sorted(s.location for s in sites) == ["i-80", "us-101"]
    for s in sites:
        assert len(s) == 20
        expected = 40.0 if s.location == "i-80" else 60.0
        np.testing.assert_allclose(s.data["speed"], expected * FT)


def test_ngsim_csv_real_file_sniffs_and_reads(ngsim_csv):
    assert sniff_format(ngsim_csv) == "ngsim-csv"
    (tr,) = read_tracks(ngsim_csv)
    assert len(tr) == 215_244 and tr.n_vehicles == 2283
    assert not tr.has_lateral and not tr.has_size  # those columns are zero in this file


def _highd(tmp_path: Path) -> Path:
    """Two cars per direction on a highD-like recording (image x right, y down)."""
    upper, lower = [1.0, 4.75, 8.5], [12.0, 15.75, 19.5]  # lane markings [m]
    rows, meta = [], []
    for vid, direction, lane_id, y_top in (
        (1, 1, 2, 5.5),
        (2, 1, 3, 1.9),
        (3, 2, 5, 12.9),
        (4, 2, 6, 16.6),
    ):
        sign = -1 if direction == 1 else 1
        for frame in range(1, 51):
            x = (300.0 if direction == 1 else 10.0) + sign * 1.2 * frame
            rows.append(
                dict(
                    frame=frame,
                    id=vid,
                    x=x,
                    y=y_top,
                    width=4.5,
                    height=1.8,
                    xVelocity=sign * 30.0,
                    yVelocity=0.0,
                    xAcceleration=sign * 0.5,
                    yAcceleration=0.0,
                    precedingId=0,
                    followingId=0,
                    laneId=lane_id,
                )
            )
        meta.append(dict(id=vid, drivingDirection=direction, numFrames=50))
    pd.DataFrame(rows).to_csv(tmp_path / "01_tracks.csv", index=False)
    pd.DataFrame(meta).to_csv(tmp_path / "01_tracksMeta.csv", index=False)
    pd.DataFrame(
        [
            dict(
                id=1,
                frameRate=25,
                upperLaneMarkings=";".join(map(str, upper)),
                lowerLaneMarkings=";".join(map(str, lower)),
            )
        ]
    ).to_csv(tmp_path / "01_recordingMeta.csv", index=False)
    return tmp_path / "01_tracks.csv"


def test_highd_flips_direction_one_and_measures_from_left_edge(tmp_path):
    sites = {s.location: s for s in read_tracks(_highd(tmp_path))}
    assert set(sites) == {"highd-01-dir1", "highd-01-dir2"}
    for s in sites.values():
        assert s.fps == 25.0
        d = s.data
        for _, car in d.groupby("vehicle_id"):
            assert (np.diff(car["x"].to_numpy()) > 0).all()  # x grows with travel
        np.testing.assert_allclose(d["speed"], 30.0)
    d1 = sites["highd-01-dir1"].data.groupby("vehicle_id").first()
    # Moving left, the driver's left is the lower marking (8.5 m): lane 3 (image) is leftmost.
    assert d1.loc[2, "lane"] == 1 and d1.loc[1, "lane"] == 2
    assert d1.loc[2, "y"] == pytest.approx(8.5 - (1.9 + 0.9))
    assert d1.loc[1, "accel"] == pytest.approx(0.5)  # decelerating in image x = speeding up
    d2 = sites["highd-01-dir2"].data.groupby("vehicle_id").first()
    assert d2.loc[3, "lane"] == 1 and d2.loc[4, "lane"] == 2
    assert d2.loc[3, "y"] == pytest.approx(12.9 + 0.9 - 12.0)
    assert d2.loc[3, "x"] == pytest.approx(10.0 + 1.2 + 4.5)  # front bumper


runner = CliRunner()


def run_features(*args: str):
    return runner.invoke(cli, ["features", *args])


def _ngsim_lines(n: int = 5) -> list[str]:
    lines = []
    for i in range(n):
        row = dict.fromkeys(NGSIM_COLUMNS, 0)
        row.update(
            Vehicle_ID=1, Frame_ID=i + 1, Local_X=6.0, Local_Y=10.0 * i, v_Vel=40.0, Lane_ID=1
        )
        lines.append(" ".join(str(row[c]) for c in NGSIM_COLUMNS))
    return lines


BAD_INPUTS = {
    "extra column": (lambda ls: ls[:2] + [ls[2] + " 7"] + ls[3:], "line 3", "extra columns"),
    "missing column": (
        lambda ls: ls[:3] + [ls[3].rsplit(" ", 1)[0]] + ls[4:],
        "line 4",
        "missing columns",
    ),
    "non-numeric cell": (
        lambda ls: ls[:1] + [ls[1].replace(" 40.0 ", " fast ")] + ls[2:],
        "line 2, column 'v_Vel'",
        "not a finite number",
    ),
    "duplicated frame": (
        lambda ls: ls[:3] + [ls[2]] + ls[3:],
        "line 4, column 'frame'",
        "duplicated (vehicle_id, frame)",
    ),
    "frame backwards": (
        lambda ls: [ls[0], ls[2], ls[1]] + ls[3:],
        "line 3, column 'frame'",
        "goes backwards",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_cli_bad_ngsim_txt_names_file_line_column(tmp_path, case):
    mutate, where, what = BAD_INPUTS[case]
    src = tmp_path / "bad.txt"
    src.write_text("\n".join(mutate(_ngsim_lines())) + "\n")
    out = tmp_path / "out.csv"
    result = run_features(str(src), "--out", str(out))
    assert result.exit_code == 2
    message = result.stderr.strip()
    assert len(message.splitlines()) == 1, message
    assert message.startswith(f"error: {src}, {where}")
    assert what in message
    assert "Traceback" not in result.output + result.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.csv*"))


def test_cli_empty_file(tmp_path):
    src = tmp_path / "empty.txt"
    src.write_text("")
    result = run_features(str(src), "--out", str(tmp_path / "o.csv"))
    assert result.exit_code == 2
    assert f"error: {src}: the file is empty" in result.stderr


def test_cli_unreadable_paths(tmp_path):
    missing = tmp_path / "nope.txt"
    result = run_features(str(missing), "--out", str(tmp_path / "o.csv"))
    assert result.exit_code == 2 and f"error: {missing}: no such file" in result.stderr
    result = run_features(str(tmp_path), "--out", str(tmp_path / "o.csv"))
    assert result.exit_code == 2 and "not a regular file" in result.stderr
    garbage = tmp_path / "garbage.txt.gz"
    garbage.write_bytes(b"\x1f\x8b not really gzip")
    result = run_features(str(garbage), "--out", str(tmp_path / "o.csv"))
    assert result.exit_code == 2 and f"error: {garbage}" in result.stderr
    assert not (tmp_path / "o.csv").exists()


def test_cli_csv_missing_column(tmp_path):
    src = tmp_path / "x.csv"
    src.write_text("Vehicle_ID,Frame_ID,Local_X\n1,1,0\n")
    result = run_features(str(src), "--out", str(tmp_path / "o.csv"))
    assert result.exit_code == 2
    assert f"error: {src}, line 1: missing column(s)" in result.stderr
    assert "Local_Y" in result.stderr


def test_cli_csv_unknown_column(tmp_path):
    header = ",".join([*NGSIM_COLUMNS, "Colour"])
    src = tmp_path / "x.csv"
    src.write_text(header + "\n" + ",".join(["1"] * (len(NGSIM_COLUMNS) + 1)) + "\n")
    result = run_features(str(src), "--out", str(tmp_path / "o.csv"))
    assert result.exit_code == 2 and "unexpected column(s) ['Colour']" in result.stderr


def test_cli_writes_parquet_and_csv(tmp_path):
    src = tmp_path / "t.txt.gz"
    write_ngsim_txt(sample_tracks(), src)
    for name in ("f.parquet", "f.csv"):
        result = run_features(str(src), "--out", str(tmp_path / name))
        assert result.exit_code == 0, result.stderr
    a = pd.read_parquet(tmp_path / "f.parquet")
    b = pd.read_csv(tmp_path / "f.csv")
    assert list(a["vehicle_id"]) == [3, 8, 9]
    np.testing.assert_allclose(a["v_avg"], b["v_avg"], rtol=1e-12)


def test_cli_window_option_gives_rows_per_window(tmp_path):
    src = tmp_path / "t.txt"
    write_ngsim_txt(sample_tracks(), src)
    out = tmp_path / "w.csv"
    result = run_features(str(src), "--out", str(out), "--window", "2")
    assert result.exit_code == 0, result.stderr
    table = pd.read_csv(out)
    assert len(table) == 3 * 2  # 50 frames each: two complete 2-second windows
    assert set(table["t_end"] - table["t_start"]) == {2.0}


def test_cli_rejects_bad_options(tmp_path):
    src = tmp_path / "t.txt"
    write_ngsim_txt(sample_tracks(), src)
    result = run_features(str(src), "--out", str(tmp_path / "o.json"))
    assert result.exit_code == 2 and "expected a .parquet or .csv" in result.stderr
    result = run_features(str(src), "--out", str(tmp_path / "o.csv"), "--k-s", "-1")
    assert result.exit_code == 2 and "`k_s` must be" in result.stderr


def test_gzip_writer_output_is_valid_gzip(tmp_path):
    path = tmp_path / "a.txt.gz"
    write_ngsim_txt(sample_tracks(), path)
    text = gzip.decompress(path.read_bytes()).decode()
    assert len(text.splitlines()) == 150
    assert len(text.splitlines()[0].split()) == 18


def test_read_tracks_rejects_unknown_format(tmp_path):
    src = tmp_path / "t.txt"
    write_ngsim_txt(sample_tracks(), src)
    with pytest.raises(TrackDataError, match="`format` must be one of"):
        read_tracks(src, format="excel")
    with pytest.raises(TrackDataError, match="not highd"):
        read_tracks(src, format="highd")
