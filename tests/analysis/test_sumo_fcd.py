"""SUMO FCD reader: hand-written FCD files whose road-frame values are known by construction."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from analysis.readers import read_tracks
from analysis.readers.sumo_fcd import read_sumo_fcd
from analysis.sumo_geometry import SumoRoad
from analysis.tracks import TrackDataError

# A 3-lane road along +X, left edge on Y = 0, lanes 3.2 m wide (SUMO's default), so SUMO lane
# index 2 (leftmost) has its centre at Y = -1.6 and index 0 (rightmost) at Y = -8.0.
# Vehicle "a" drives in the leftmost lane at 10 m/s, "b" in the rightmost at 20 m/s; both
# heading east (angle 90), so the front bumper and the centre share Y.


def _veh(vid: str, x: float, y: float, speed: float, lane: str, acc: float) -> str:
    return (
        f'        <vehicle id="{vid}" x="{x:.2f}" y="{y:.2f}" angle="90.00" type="t" '
        f'speed="{speed:.2f}" pos="{x:.2f}" lane="{lane}" slope="0.00" acceleration="{acc:.2f}"/>\n'
    )


def _step(t: float, *rows: str) -> str:
    return f'    <timestep time="{t:.2f}">\n' + "".join(rows) + "    </timestep>\n"


FCD = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">\n'
    + _step(1.0, _veh("a", 5, -1.6, 10, "e_2", 0.5), _veh("b", 2, -8, 20, "e_0", 0))
    + _step(1.1, _veh("a", 6, -1.6, 10, "e_2", 0.5), _veh("b", 4, -8, 20, "e_0", 0))
    + _step(
        1.2,
        _veh("a", 7, -1.6, 10, "e_2", 0.5),
        _veh("b", 6, -8, 20, "e_0", 0),
        '        <person id="p" x="0" y="0" angle="0" speed="1" pos="0" edge="e" slope="0"/>\n',
    )
    + "</fcd-export>\n"
)


def _write(tmp_path: Path, text: str, name: str = "run.fcd.xml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_fcd_with_geometry_gives_exact_road_frame(tmp_path: Path) -> None:
    geometry = SumoRoad(
        origin_x=0.0, origin_y=0.0, angle_deg=90.0, lane_width=3.2, lanes=3, length_m=100.0
    )
    (tr,) = read_sumo_fcd(_write(tmp_path, FCD), geometry=geometry)
    d = tr.data
    assert tr.fps == pytest.approx(10.0)
    assert tr.meta["sumo_ids"] == {1: "a", 2: "b"}
    assert d["vehicle_id"].tolist() == [1, 1, 1, 2, 2, 2]
    assert d["frame"].tolist() == [10, 11, 12, 10, 11, 12]
    np.testing.assert_allclose(d["x"], [5, 6, 7, 2, 4, 6])
    np.testing.assert_allclose(d["y"], [1.6, 1.6, 1.6, 8.0, 8.0, 8.0])
    assert d["lane"].tolist() == [1, 1, 1, 3, 3, 3]
    np.testing.assert_allclose(d["speed"], [10, 10, 10, 20, 20, 20])
    np.testing.assert_allclose(d["accel"], [0.5, 0.5, 0.5, 0, 0, 0])
    # different lanes: nobody leads or follows anybody
    assert (d["preceding"] == 0).all() and (d["following"] == 0).all()
    assert not tr.has_size


def test_fcd_without_geometry_estimates_the_same_frame(tmp_path: Path) -> None:
    # x is measured from the smallest front-bumper position (2.0), lanes and width from lane ids
    (tr,) = read_tracks(_write(tmp_path, FCD), format="sumo")
    d = tr.data
    np.testing.assert_allclose(d["x"], np.array([5, 6, 7, 2, 4, 6]) - 2.0, atol=1e-9)
    np.testing.assert_allclose(d["y"], [1.6, 1.6, 1.6, 8.0, 8.0, 8.0], atol=1e-9)
    assert d["lane"].tolist() == [1, 1, 1, 3, 3, 3]
    assert tr.meta["geometry"] == "estimated"


def test_fcd_same_lane_leader_and_integer_ids_and_gzip(tmp_path: Path) -> None:
    text = FCD.replace('id="a"', 'id="7"').replace('id="b"', 'id="9"').replace("-8.00", "-1.60")
    text = text.replace('lane="e_0"', 'lane="e_2"')
    p = tmp_path / "run.fcd.xml.gz"
    p.write_bytes(gzip.compress(text.encode()))
    (tr,) = read_sumo_fcd(p)
    d = tr.data
    assert d["vehicle_id"].tolist() == [7, 7, 7, 9, 9, 9]
    # 9 is behind 7 in the same lane in every frame (x 2, 4, 6 against 5, 6, 7)
    assert d.loc[d["vehicle_id"] == 9, "preceding"].tolist() == [7, 7, 7]
    assert d.loc[d["vehicle_id"] == 7, "following"].tolist() == [9, 9, 9]
    assert "sumo_ids" not in tr.meta


def test_fcd_heading_moves_centre_laterally(tmp_path: Path) -> None:
    # a 4 m car heading 30 deg left of east: its centre is 2 m behind the bumper along its
    # heading, i.e. 2 sin(30 deg) = 1 m to the right of the bumper
    text = (
        '<fcd-export><timestep time="0.00"><vehicle id="c" x="10" y="-3" angle="60" speed="5"'
        ' length="4" width="2"/></timestep></fcd-export>'
    )
    g = SumoRoad(origin_x=0.0, origin_y=0.0, angle_deg=90.0, lane_width=3.5, lanes=2, length_m=50)
    (tr,) = read_sumo_fcd(_write(tmp_path, text), geometry=g)
    row = tr.data.iloc[0]
    assert row["x"] == pytest.approx(10.0)
    assert row["y"] == pytest.approx(4.0)
    assert row["lane"] == 2
    assert row["length"] == 4.0 and row["width"] == 2.0


@pytest.mark.parametrize(
    ("text", "line", "column", "words"),
    [
        (FCD.replace(' speed="20.00" pos="4.00"', ' pos="4.00"'), 9, "speed", "lacks"),
        (FCD.replace('x="6.00" y="-1.60"', 'x="six" y="-1.60"'), 8, "x", "not a number"),
        (FCD.replace('time="1.20"', 'time="1.05"'), 11, "time", "does not increase"),
        (FCD.replace("</timestep>\n</fcd-export>", "</fcd-export>"), 15, None, "malformed"),
        ("<routes>\n</routes>\n", 1, None, "fcd-export"),
    ],
)
def test_fcd_bad_input_names_line_and_attribute(
    tmp_path: Path, text: str, line: int, column: str | None, words: str
) -> None:
    with pytest.raises(TrackDataError) as info:
        read_sumo_fcd(_write(tmp_path, text))
    err = info.value
    assert err.line == line
    assert err.column == column
    assert words in str(err)
    assert "run.fcd.xml" in str(err)


def test_fcd_without_vehicles_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(TrackDataError, match="no <vehicle> rows"):
        read_sumo_fcd(_write(tmp_path, '<fcd-export><timestep time="0"/></fcd-export>'))


def test_fcd_duplicate_vehicle_in_a_timestep_is_an_error(tmp_path: Path) -> None:
    line = '<vehicle id="a" x="1" y="-1.6" angle="90" speed="1"/>'
    text = f'<fcd-export><timestep time="0.00">{line}{line}</timestep></fcd-export>'
    with pytest.raises(TrackDataError, match="duplicated"):
        read_sumo_fcd(_write(tmp_path, text))
