"""Sample traffic without SUMO: the committed sample, the type table, the frame conversion, AUCs.

The AUC tests read the committed ``analysis/data/sample_traffic.txt.gz`` through the NGSIM reader
and the project's own features, so they show that the features tell the driver types apart.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.readers import read_tracks
from analysis.simulation import (
    DEFAULT_MIX,
    DRIVER_TYPES,
    SAMPLE_TRAFFIC,
    SAMPLE_TRAFFIC_TYPES,
    SumoRoad,
    parse_mix,
    read_driver_types,
    road_to_sumo,
    sumo_to_road,
    types_path,
)
from analysis.simulation.figures import (
    mann_whitney_auc,
    plot_feature_boxes,
    separation_table,
    window_features,
)
from analysis.tracks import TrackDataError

WINDOW_S = 10.0


@pytest.fixture(scope="module")
def sample_table() -> pd.DataFrame:
    (tracks,) = read_tracks(SAMPLE_TRAFFIC)
    return window_features(tracks, read_driver_types(SAMPLE_TRAFFIC_TYPES), window_s=WINDOW_S)


def test_sample_is_small_and_has_enough_of_every_type(sample_table: pd.DataFrame) -> None:
    assert SAMPLE_TRAFFIC.stat().st_size < 5_000_000
    counts = sample_table["driver_type"].value_counts()
    print("vehicles with a full window per type:", counts.to_dict())
    # the sample's mix has the four original types (the behaviour types are in the study mix)
    assert set(counts.index) == {k for k, share in DEFAULT_MIX.items() if share > 0}
    assert set(counts.index) < set(DRIVER_TYPES)
    assert (counts >= 40).all()


def test_sample_is_read_without_sumo() -> None:
    # reading the sample and computing its features must not pull in libsumo
    code = (
        "import sys\n"
        "from analysis.simulation import SAMPLE_TRAFFIC, SAMPLE_TRAFFIC_TYPES, read_driver_types\n"
        "from analysis.simulation.figures import feature_table\n"
        "feature_table(SAMPLE_TRAFFIC, SAMPLE_TRAFFIC_TYPES, window_s=10.0)\n"
        "assert 'libsumo' not in sys.modules and 'traci' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_sample_tracks_are_in_the_section_and_in_the_road_frame() -> None:
    (tracks,) = read_tracks(SAMPLE_TRAFFIC)
    d = tracks.data
    assert tracks.fps == 10.0
    # NGSIM feet are written to 0.001 ft (0.3 mm)
    assert d["x"].between(0.0, 500.0 + 1e-3).all()
    # 5 lanes of 3.7 m: centres inside the road, lane = floor(y / 3.7) + 1
    assert d["y"].between(0.0, 5 * 3.7).all()
    # (either side of a lane line within the 0.001 ft rounding of the file)
    lo = np.clip(np.floor((d["y"] - 1e-3) / 3.7) + 1, 1, 5)
    hi = np.clip(np.floor((d["y"] + 1e-3) / 3.7) + 1, 1, 5)
    assert ((d["lane"] == lo) | (d["lane"] == hi)).all()
    assert set(d["lane"].unique()) == {1, 2, 3, 4, 5}
    # a leader is ahead in the same lane and frame
    lead = d[d["preceding"] > 0].merge(
        d, left_on=["preceding", "frame"], right_on=["vehicle_id", "frame"], suffixes=("", "_l")
    )
    assert len(lead) > 0.5 * (d["preceding"] > 0).sum()
    assert (lead["x_l"] >= lead["x"]).all() and (lead["lane_l"] == lead["lane"]).all()


def _print_auc(name: str, value: float) -> None:
    print(f"AUC {name}: {value:.3f}")


@pytest.mark.parametrize(
    ("feature", "positive", "negative"),
    [
        ("j_l", "weaving", "careful"),
        ("s_center", "weaving", "careful"),
        ("v_avg", "aggressive", "timid"),
        ("v_nei", "aggressive", "timid"),
    ],
)
def test_features_separate_the_driver_types(
    sample_table: pd.DataFrame, feature: str, positive: str, negative: str
) -> None:
    a = sample_table.loc[sample_table["driver_type"] == positive, feature].to_numpy()
    b = sample_table.loc[sample_table["driver_type"] == negative, feature].to_numpy()
    assert np.isfinite(a).all() and np.isfinite(b).all()
    auc = mann_whitney_auc(a, b)
    _print_auc(f"{feature} {positive} > {negative}", auc)
    assert auc >= 0.9


def test_separation_table_is_symmetric_in_its_pairs(sample_table: pd.DataFrame) -> None:
    table = separation_table(sample_table)
    print(table.round(3).to_string())
    assert table.loc["careful>weaving", "j_l"] == pytest.approx(
        1.0
        - mann_whitney_auc(
            sample_table.loc[sample_table["driver_type"] == "weaving", "j_l"],
            sample_table.loc[sample_table["driver_type"] == "careful", "j_l"],
        )
    )


def test_mann_whitney_auc_by_hand() -> None:
    assert mann_whitney_auc([3, 4], [1, 2]) == 1.0
    assert mann_whitney_auc([1, 2], [3, 4]) == 0.0
    # pairs (1,1) tie = 1/2, (1,0) wins, (0,1) loses, (0,0) tie... 4 pairs: [1,1] vs [1,0]
    # (1>1)=.5, (1>0)=1, (1>1)=.5, (1>0)=1 -> 3/4
    assert mann_whitney_auc([1, 1], [1, 0]) == 0.75
    assert mann_whitney_auc([2, np.nan], [1]) == 1.0
    with pytest.raises(ValueError, match="non-empty"):
        mann_whitney_auc([np.nan], [1.0])


def test_box_plot_png_is_written(sample_table: pd.DataFrame, tmp_path: Path) -> None:
    out = plot_feature_boxes(sample_table, tmp_path / "boxes.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 20_000


def test_parse_mix_normalises_and_names_bad_items() -> None:
    assert parse_mix("aggressive=1,careful=3") == {
        "aggressive": 0.25,
        "careful": 0.75,
        "timid": 0.0,
        "weaving": 0.0,
        "tailgater": 0.0,
        "cutter": 0.0,
        "brake_checker": 0.0,
        "lane_switcher": 0.0,
    }
    with pytest.raises(ValueError, match="unknown driver type 'sporty'"):
        parse_mix("sporty=1")
    with pytest.raises(ValueError, match="'careful=x'.*not a number"):
        parse_mix("careful=x")
    with pytest.raises(ValueError, match="TYPE=SHARE"):
        parse_mix("careful")
    with pytest.raises(ValueError, match=">= 0"):
        parse_mix("careful=-1")
    with pytest.raises(ValueError, match="at least one"):
        parse_mix("careful=0")


def test_driver_types_order_the_parameters_as_documented() -> None:
    ag, ca, ti, we = (DRIVER_TYPES[k] for k in ("aggressive", "careful", "timid", "weaving"))
    assert ag.tau < ca.tau < ti.tau
    assert ag.speed_factor > ca.speed_factor > ti.speed_factor
    assert ag.min_gap < ca.min_gap < ti.min_gap
    assert ag.lc_assertive > ca.lc_assertive > ti.lc_assertive
    assert we.weave is not None and we.lat_alignment == "arbitrary"
    assert all(t.weave is None for t in (ag, ca, ti))
    attrs = ag.vtype_attributes()
    assert attrs["tau"] == "0.6" and attrs["speedFactor"] == "normc(1.25,0.05,0.2,2)"
    assert attrs["lcOvertakeRight"] == "1"


def test_types_path_names() -> None:
    assert types_path("a/b.txt.gz") == Path("a/b.types.csv")
    assert types_path("b.txt") == Path("b.types.csv")
    assert types_path("b") == Path("b.types.csv")


def test_read_driver_types_rejects_duplicates(tmp_path: Path) -> None:
    p = tmp_path / "x.types.csv"
    p.write_text("vehicle_id,driver_type\n1,careful\n1,timid\n")
    with pytest.raises(TrackDataError, match="appears twice") as info:
        read_driver_types(p)
    assert info.value.line == 3
    p.write_text("vehicle_id,type\n1,careful\n")
    with pytest.raises(TrackDataError, match="driver_type"):
        read_driver_types(p)


GEOMETRY = SumoRoad(
    origin_x=0.0, origin_y=0.0, angle_deg=90.0, lane_width=3.7, lanes=5, length_m=500.0
)


def test_sumo_to_road_on_the_freeway_by_hand() -> None:
    # SUMO lane 0 (rightmost of 5) has its centre at Y = -(4.5 * 3.7) = -16.65
    x, y, lane = sumo_to_road(
        np.array([100.0, 250.0]), np.array([-16.65, -1.85]), np.array([90.0, 90.0]), 4.8, GEOMETRY
    )
    np.testing.assert_allclose(x, [100.0, 250.0])
    np.testing.assert_allclose(y, [16.65, 1.85])
    assert lane.tolist() == [5, 1]


def test_road_to_sumo_inverts_sumo_to_road_on_a_rotated_road() -> None:
    rng = np.random.default_rng(0)
    g = SumoRoad(origin_x=12.0, origin_y=-40.0, angle_deg=33.0, lane_width=3.5, lanes=4,
                     length_m=300.0)  # fmt: skip
    x = rng.uniform(0, 300, 50)
    y = rng.uniform(0, 14, 50)
    heading = rng.uniform(-0.2, 0.2, 50)
    length = rng.uniform(4, 12, 50)
    X, Y, angle = road_to_sumo(x, y, heading, length, g)
    x2, y2, lane = sumo_to_road(X, Y, angle, length, g)
    np.testing.assert_allclose(x2, x, atol=1e-9)
    np.testing.assert_allclose(y2, y, atol=1e-9)
    np.testing.assert_array_equal(lane, np.floor(y / 3.5).astype(int) + 1)
    # heading 0 means travelling along the road: SUMO angle equals the road's angle
    assert road_to_sumo(10.0, 1.0, 0.0, 4.0, g)[2] == pytest.approx(33.0)
