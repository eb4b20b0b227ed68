"""The behaviours of driver types that SUMO's parameters cannot give, run in real SUMO.

A brake checker brakes hard only with a close follower; a lane switcher changes lanes again and
again on an empty road; a tailgater closes up to its short headway; the study mix with all eight
types is reproducible from its seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.simulation import DRIVER_TYPES, PlacedVehicle, run_scenario, write_scenario
from analysis.simulation.drivers import STUDY_MIX, parse_mix

pytestmark = [pytest.mark.sumo, pytest.mark.usefixtures("need_libsumo")]


def _run(tmp_path: Path, placed: list[PlacedVehicle], end_s: float) -> pd.DataFrame:
    # demand so low that the placed vehicles are alone on their stretch
    files = write_scenario(
        tmp_path, mix="careful=1", demand_vphpl=1.0, end_s=end_s, seed=2, extra_vehicles=placed
    )
    result = run_scenario(files, record_from_s=1.0, record_to_s=end_s)
    ids = result.vehicles.set_index("vehicle_id")["sumo_id"]
    d = result.tracks.data
    return d.assign(sumo_id=ids.reindex(d["vehicle_id"]).to_numpy())


def test_a_brake_checker_brakes_hard_at_a_close_follower_and_not_alone(tmp_path: Path) -> None:
    check = DRIVER_TYPES["brake_checker"].brake_check
    assert check is not None
    followed = _run(
        tmp_path / "followed",
        [
            PlacedVehicle("checker", "brake_checker", depart_s=1.0, lane=3, x_m=60.0, speed=25.0),
            PlacedVehicle("close", "tailgater", depart_s=1.0, lane=3, x_m=48.0, speed=25.0),
        ],
        end_s=25.0,
    )
    leader = followed[followed["sumo_id"] == "checker"].set_index("frame")
    behind = followed[followed["sumo_id"] == "close"].set_index("frame")
    both = leader.join(behind, suffixes=("", "_f"), how="inner")
    headway = (both["x"] - both["length"] - both["x_f"]) / both["speed_f"].clip(lower=0.1)
    hard = both["accel"] <= -0.9 * check.decel
    assert hard.any(), "no hard braking with a follower at a short headway"
    # it braked while followed within the trigger headway
    assert (headway[hard] < check.trigger_headway_s + 0.5).all()

    alone = _run(
        tmp_path / "alone",
        [PlacedVehicle("checker", "brake_checker", depart_s=1.0, lane=3, x_m=60.0, speed=25.0)],
        end_s=25.0,
    )
    solo = alone[alone["sumo_id"] == "checker"]
    # surging alone changes speed, but never by a brake check's hard braking
    assert solo["accel"].min() > -0.9 * check.decel


def test_a_lane_switcher_changes_lanes_again_and_again_on_an_empty_road(tmp_path: Path) -> None:
    d = _run(
        tmp_path,
        [PlacedVehicle("switcher", "lane_switcher", depart_s=1.0, lane=3, x_m=0.0, speed=20.0)],
        end_s=30.0,
    )
    lanes = d.loc[d["sumo_id"] == "switcher", "lane"].to_numpy()
    changes = int(np.count_nonzero(np.diff(lanes)))
    # a request every 3-5 s over about 25 s on the section: at least four carried out
    assert changes >= 4
    assert np.abs(np.diff(lanes)).max() == 1  # one lane at a time


def test_a_tailgater_closes_up_to_its_short_headway(tmp_path: Path) -> None:
    d = _run(
        tmp_path,
        [
            PlacedVehicle("lead", "careful", depart_s=1.0, lane=5, x_m=80.0, speed=22.0),
            PlacedVehicle("tail", "tailgater", depart_s=1.0, lane=5, x_m=30.0, speed=22.0),
        ],
        end_s=30.0,
    )
    lead = d[d["sumo_id"] == "lead"].set_index("frame")
    tail = d[d["sumo_id"] == "tail"].set_index("frame")
    both = lead.join(tail, suffixes=("", "_t"), how="inner")
    same_lane = both["lane"] == both["lane_t"]
    headway = (both["x"] - both["length"] - both["x_t"]) / both["speed_t"]
    # SUMO's Krauss keeps the tailgater's tau (0.3 s) plus its standstill gap: well under 1 s
    assert same_lane.mean() > 0.9
    assert headway[same_lane].iloc[-50:].median() < 0.7


def test_the_study_mix_holds_every_type_and_one_seed_is_one_run(tmp_path: Path) -> None:
    assert set(parse_mix(dict(STUDY_MIX))) == set(DRIVER_TYPES)
    assert all(share > 0 for share in parse_mix(dict(STUDY_MIX)).values())
    runs = []
    for name in ("one", "two"):
        files = write_scenario(
            tmp_path / name, mix=dict(STUDY_MIX), demand_vphpl=1200.0, end_s=50.0, seed=9
        )
        runs.append(run_scenario(files, record_from_s=30.0, record_to_s=50.0))
    pd.testing.assert_frame_equal(runs[0].tracks.data, runs[1].tracks.data)
    pd.testing.assert_frame_equal(runs[0].vehicles, runs[1].vehicles)
