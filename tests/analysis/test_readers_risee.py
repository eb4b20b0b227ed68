"""The RISEE reader on real scenario files (../shared/data/risee; Wu et al., ITSC 2025, CC BY 4.0).

Slices of real files are written to a temporary folder beside a copy of the map for the
bad-input cases; nothing from ../shared is copied into the repository.
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis.features import compute_features
from analysis.kinematics import smoothed_kinematics
from analysis.readers import read_tracks, sniff_format
from analysis.readers.opendrive import load_lane_frame
from analysis.readers.risee import EGO_ID, artefact_trim, read_risee
from analysis.tracks import TrackDataError
from app.cli import cli


@pytest.fixture(scope="module")
def scenario_1(risee_dir: Path):
    (tracks,) = read_tracks(risee_dir / "trajectories" / "scenario_001.csv")
    return tracks


@pytest.fixture
def slice_dir(risee_dir: Path, tmp_path: Path) -> Path:
    """The first 400 frames of scenario 1 in tmp/trajectories, the map in tmp/."""
    (tmp_path / "trajectories").mkdir()
    shutil.copyfile(risee_dir / "map.xodr", tmp_path / "map.xodr")
    lines = (risee_dir / "trajectories" / "scenario_001.csv").read_text().splitlines()[:401]
    (tmp_path / "trajectories" / "s.csv").write_text("\n".join(lines) + "\n")
    return tmp_path


def _width(xodr: Path, road: str, lane: int, s: float) -> float:
    """A lane's width straight from the map's polynomial ``a + b ds + c ds² + d ds³``."""
    root = ET.parse(xodr).getroot()
    node = root.find(f"road[@id='{road}']/lanes/laneSection/right/lane[@id='{lane}']")
    assert node is not None
    records = [w.attrib for w in node.findall("width")]
    rec = [r for r in records if float(r["sOffset"]) <= s][-1]
    ds = s - float(rec["sOffset"])
    a, b, c, d = (float(rec[k]) for k in "abcd")
    return a + b * ds + c * ds**2 + d * ds**3


def test_map_frame_has_the_maps_lanes_and_widths(risee_dir: Path):
    frame = load_lane_frame(risee_dir / "map.xodr")
    assert frame.roads == ("1", "30")  # the main road; road 23 is not linked to it
    assert frame.lane_ids == ((-2, -3, -5), (-2, -3, -4))  # the gore (-4 on road 1) left out
    assert frame.length == pytest.approx(99.805 + 237.277, abs=0.01)
    # Widths on both roads, at sample points and between them, equal the map's polynomials.
    for road, base, lanes in (("1", 0.0, (-2, -3, -5)), ("30", frame.s[998], (-2, -3, -4))):
        for s_local in (0.0, 33.33, 61.05, 88.0):
            inner, outer = frame.boundaries(np.array([base + s_local]))
            for k, lane in enumerate(lanes):
                want = _width(risee_dir / "map.xodr", road, lane, s_local)
                assert inner[k, 0] - outer[k, 0] == pytest.approx(want, abs=2e-3), (road, lane)


def test_reader_puts_scenario_1_in_the_road_frame(scenario_1, risee_dir: Path):
    tr = scenario_1
    assert sniff_format(risee_dir / "trajectories" / "scenario_001.csv") == "risee"
    assert tr.fps == 60.0 and tr.location == "scenario_001"
    # The ego and the two recorded actors; actor 13 (zeros) and 14 (empty) are absent.
    assert sorted(tr.data["vehicle_id"].unique()) == [EGO_ID, 11, 12]
    assert tr.meta["types"] == {EGO_ID: "Truck", 11: "Car", 12: "Car"}
    d = tr.data
    assert set(d["lane"]) <= {1, 2, 3}
    width = load_lane_frame(risee_dir / "map.xodr").boundaries(d["x"].to_numpy())
    road_width = (width[0] - width[1]).sum(axis=0)
    assert ((d["y"] > 0) & (d["y"] < road_width)).all()
    # x grows with travel, and is the front bumper: half a length ahead of the centre.
    for _, g in d.groupby("vehicle_id"):
        assert (np.diff(g["x"].to_numpy()) > 0).all()
    raw = pd.read_csv(risee_dir / "trajectories" / "scenario_001.csv")
    frame = load_lane_frame(risee_dir / "map.xodr")
    ego = d[d["vehicle_id"] == EGO_ID]
    rows = raw.set_index("Frame").loc[ego["frame"]]
    s_centre, _ = frame.project(rows["Ego_PosX(M)"].to_numpy(), rows["Ego_PosY(M)"].to_numpy())
    # Half the length along the yaw, within 0.15 rad of the road here: L/2·cos(Δψ), and up to
    # 1% more where the road bends (arc length 9 m right of the reference line).
    offset = ego["x"].to_numpy() - s_centre
    assert (offset <= 1.01 * 5.53 / 2).all() and (offset >= 5.53 / 2 * np.cos(0.15)).all()
    assert ego["length"].iloc[0] == 5.53 and ego["width"].iloc[0] == 2.69


def test_spawn_and_stop_artefacts_are_trimmed(scenario_1, risee_dir: Path):
    raw = pd.read_csv(risee_dir / "trajectories" / "scenario_001.csv")
    recorded = raw["Ego_LinearAccelerationX(M/S2)"].to_numpy()
    assert np.abs(recorded[:60]).max() > 100  # the spawn in the first second
    trimmed = scenario_1.meta["trimmed_frames"]
    assert trimmed[EGO_ID][0] > 0.4 * 60 and trimmed[11][1] > 0  # actor 11 stops at the end
    kin = smoothed_kinematics(scenario_1)
    assert np.abs(kin["ax"]).max() < 7.0  # what is left is driving


def test_artefact_trim_closed_form():
    # 2 s at rest, a spawn jump to 20 m/s, 5 s at 20 m/s, then a stop at 50 m/s² in 0.4 s.
    fps = 60.0
    v = np.r_[np.zeros(120), np.full(300, 20.0), np.linspace(20.0, 0.0, 24)]
    x = np.concatenate(([0.0], np.cumsum(v[:-1]) / fps))
    n_start, n_end = artefact_trim(x, np.zeros_like(x), fps)
    # Speed over 0.1 s (6 frames) ramps on frames 118-122; the acceleration, the difference of
    # speeds 6 frames apart, is then wild (33 m/s²) on frames 115-125. Drop through 125, plus
    # 0.2 s (12 frames) of margin: 126 + 12.
    assert n_start == 126 + 12
    # The stop begins at frame 420; the acceleration passes 6 m/s² first on frame 418
    # (-8.7 m/s²), 26 frames from the end: 26 + 12.
    assert n_end == 26 + 12
    steady = np.arange(600) * 25.0 / fps
    assert artefact_trim(steady, np.zeros(600), fps) == (0, 0)


def test_features_of_a_real_scenario_in_both_sets(scenario_1):
    paper = compute_features(scenario_1)
    ext = compute_features(scenario_1, feature_set="extended").set_index("vehicle_id")
    assert paper["v_avg"].between(10, 30).all()
    # Actor 12 closes on actor 11 in the same lane: it has a leader, a headway and a TTC.
    assert ext.loc[12, "n_front"] > 0 and 0 < ext.loc[12, "thw_min"] < 2.0
    assert 0 < ext.loc[12, "ttc_min"] < 20.0
    assert not ext["lengths_missing"].any()


def test_cli_reads_risee_with_the_extended_set(risee_dir: Path, tmp_path: Path):
    out = tmp_path / "f.csv"
    path = risee_dir / "trajectories" / "scenario_002.csv"
    result = CliRunner().invoke(
        cli,
        [
            "features",
            str(path),
            "--format",
            "risee",
            "--feature-set",
            "extended",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out)
    assert {"thw_min", "ttc_min", "tet3"} <= set(table.columns)
    assert (table["location"] == "scenario_002").all()


def test_absent_actor_cells_and_bad_cells_name_line_and_column(slice_dir: Path):
    path = slice_dir / "trajectories" / "s.csv"
    (tracks,) = read_risee(path)  # the slice, map found one folder up
    assert EGO_ID in set(tracks.data["vehicle_id"])
    lines = path.read_text().splitlines()
    header = lines[0].split(",")

    def broken(line_no: int, column: str, value: str) -> Path:
        rows = [ln.split(",") for ln in lines]
        rows[line_no - 1][header.index(column)] = value
        out = slice_dir / "trajectories" / f"bad-{column[:8]}.csv"
        out.write_text("\n".join(",".join(r) for r in rows) + "\n")
        return out

    with pytest.raises(TrackDataError, match=r"line 50, column 'Ego_PosY\(M\)': 'abc' is not"):
        read_risee(broken(50, "Ego_PosY(M)", "abc"))
    with pytest.raises(TrackDataError, match=r"line 80, column 'Ego_PosX\(M\)': empty cell"):
        read_risee(broken(80, "Ego_PosX(M)", ""))
    # Actor 12 is present from frame 149 on: one of its cells emptied on line 300.
    with pytest.raises(TrackDataError, match=r"line 300, column 'Actor_12_PosY\(M\)'.*some cells"):
        read_risee(broken(300, "Actor_12_PosY(M)", ""))
    with pytest.raises(TrackDataError, match=r"line 201, column 'Frame'.*follows frame"):
        read_risee(broken(201, "Frame", "5"))


def test_risee_errors_for_a_missing_map_and_a_wrong_format(slice_dir: Path, ngsim_csv: Path):
    path = slice_dir / "trajectories" / "s.csv"
    lonely = slice_dir / "lonely.csv"
    shutil.copyfile(path, lonely)
    (slice_dir / "map.xodr").rename(slice_dir / "other.xodr")
    with pytest.raises(TrackDataError, match="no map.xodr beside the file"):
        read_risee(path)
    (tracks,) = read_risee(path, map_path=slice_dir / "other.xodr")
    assert len(tracks) > 0
    with pytest.raises(TrackDataError, match="looks like ngsim-csv, not risee"):
        read_tracks(ngsim_csv, format="risee")
