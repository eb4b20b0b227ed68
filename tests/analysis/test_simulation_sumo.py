"""Sample traffic with SUMO: the network SUMO builds, a run read back through the readers,
determinism, real weaving, placed vehicles, and SUMO's own FCD output against the in-process run.

Runs need the ``sim`` extra (libsumo); they are skipped without it locally and fail in CI.
"""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.readers import read_tracks
from analysis.readers.sumo_fcd import read_sumo_fcd
from analysis.simulation import (
    DRIVER_TYPES,
    FreewayLayout,
    PlacedVehicle,
    SumoRoad,
    find_sumo_binary,
    read_driver_types,
    run_scenario,
    simulate_traffic,
    types_path,
    write_scenario,
    write_traffic,
)

pytestmark = [pytest.mark.sumo, pytest.mark.usefixtures("need_libsumo")]


@pytest.fixture(scope="module")
def one_minute(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("one_minute") / "traffic.txt.gz"
    result = simulate_traffic(minutes=1.0, seed=3, warmup_s=30.0)
    write_traffic(result.tracks, result.vehicles, out)
    return out, result


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_network_lanes_match_the_road_geometry(tmp_path: Path) -> None:
    files = write_scenario(tmp_path, layout=FreewayLayout(lanes=4, length_m=300.0), end_s=10)
    # SUMO's own lane shapes: read them back from the net netconvert wrote
    g = SumoRoad.from_net(files.net)
    assert g.lanes == 4 and g.lane_width == pytest.approx(3.7)
    assert (g.origin_x, g.origin_y, g.angle_deg) == pytest.approx((0.0, 0.0, 90.0))
    assert g.length_m == pytest.approx(300.0)
    assert files.geometry == g


def test_one_minute_run_reads_back_through_the_ngsim_reader(one_minute) -> None:
    path, result = one_minute
    (back,) = read_tracks(path)
    ours = result.tracks.data
    theirs = back.data
    assert back.fps == 10.0
    assert len(theirs) == len(ours) and result.tracks.n_vehicles > 50
    for col in ("vehicle_id", "frame", "lane", "preceding", "following"):
        np.testing.assert_array_equal(theirs[col], ours[col])
    # NGSIM text keeps 0.001 ft (and ft/s, ft/s²)
    for col in ("x", "y", "speed", "accel", "length", "width"):
        np.testing.assert_allclose(theirs[col], ours[col], atol=0.0006 * 0.3048, err_msg=col)
    # one minute of recording at 10 Hz, after the 30 s warm-up
    assert ours["frame"].min() == 300 and ours["frame"].max() == 899
    types = read_driver_types(types_path(path))
    assert sorted(types["vehicle_id"]) == sorted(ours["vehicle_id"].unique())
    assert set(types["driver_type"]) == {"aggressive", "careful", "timid", "weaving"}


def test_same_seed_gives_byte_identical_files_and_another_seed_does_not(tmp_path: Path) -> None:
    paths = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        r = simulate_traffic(minutes=0.25, seed=seed, warmup_s=20.0)
        paths.append(write_traffic(r.tracks, r.vehicles, tmp_path / f"{name}.txt.gz"))
    (a, at), (b, bt), (c, _) = paths
    assert _sha(a) == _sha(b) and _sha(at) == _sha(bt)
    assert _sha(a) != _sha(c)


def test_weaving_drivers_weave_and_careful_drivers_keep_the_centre(one_minute) -> None:
    _, result = one_minute
    d = result.tracks.data.merge(result.vehicles[["vehicle_id", "driver_type"]], on="vehicle_id")
    centre = (d["lane"] - 0.5) * 3.7
    d = d.assign(offset=d["y"] - centre)
    # vehicles that never change lane: their spread of lateral offset inside the lane
    steady = d.groupby("vehicle_id").filter(lambda g: g["lane"].nunique() == 1 and len(g) >= 50)
    spread = steady.groupby(["driver_type", "vehicle_id"])["offset"].std().groupby(level=0)
    median = spread.median()
    print("median in-lane lateral std [m]:", median.round(3).to_dict())
    assert median["weaving"] > 0.3
    assert median["careful"] < 0.05


def test_placed_vehicles_start_where_asked(tmp_path: Path) -> None:
    files = write_scenario(
        tmp_path,
        demand_vphpl=200.0,
        end_s=12.0,
        seed=1,
        extra_vehicles=[
            PlacedVehicle("ego", "ego", depart_s=1.0, lane=2, x_m=50.0, speed=20.0),
            PlacedVehicle("tailgater", "aggressive", depart_s=1.0, lane=2, x_m=30.0, speed=22.0),
        ],
    )
    assert files.extra_routes is not None
    result = run_scenario(files, record_from_s=1.0, record_to_s=3.0)
    v = result.vehicles.set_index("sumo_id")
    d = result.tracks.data
    ego = d[d["vehicle_id"] == v.loc["ego", "vehicle_id"]].iloc[0]
    tail = d[d["vehicle_id"] == v.loc["tailgater", "vehicle_id"]].iloc[0]
    assert ego["lane"] == 2 and tail["lane"] == 2
    assert ego["x"] == pytest.approx(50.0, abs=0.5) and ego["speed"] == pytest.approx(20.0, abs=0.5)
    assert tail["x"] == pytest.approx(30.0, abs=0.5)
    assert ego["y"] == pytest.approx(1.5 * 3.7, abs=0.05)
    assert v.loc["tailgater", "driver_type"] == "aggressive"
    assert tail["preceding"] == ego["vehicle_id"]


def test_on_ramp_feeds_an_auxiliary_sixth_lane(tmp_path: Path) -> None:
    result = simulate_traffic(
        minutes=0.5, layout=FreewayLayout(on_ramp=True), seed=2, warmup_s=40.0, workdir=tmp_path
    )
    d = result.tracks.data
    aux = d[d["lane"] == 6]
    assert len(aux) > 0
    # the auxiliary lane ends 200 m into the section
    assert aux["x"].max() < 200.0 + 5.0
    assert d["lane"].between(1, 6).all()


def test_sumo_fcd_output_matches_the_in_process_recording(tmp_path: Path) -> None:
    # weaving vehicles are steered through the API, which a plain `sumo` run does not do:
    # without them the command-line run and the libsumo run are the same simulation
    files = write_scenario(tmp_path, mix="aggressive=1,careful=2,timid=1", end_s=40.0, seed=4)
    fcd = tmp_path / "fcd.xml"
    subprocess.run(
        [find_sumo_binary("sumo"), "-c", str(files.config), "--fcd-output", str(fcd),
         "--fcd-output.acceleration", "true", "--begin", "0", "--end", "40"],
        check=True, capture_output=True,
    )  # fmt: skip
    sizes = {k: (t.length, t.width) for k, t in DRIVER_TYPES.items()}
    (fcd_tracks,) = read_sumo_fcd(fcd, geometry=files.geometry, sizes=sizes)
    ours = run_scenario(files, record_from_s=30.0, record_to_s=40.0)
    # SUMO writes FCD with 2 decimals; compare the same rows (inside the section, t >= 30 s)
    f = fcd_tracks.data
    numbers = ours.vehicles.set_index("sumo_id")["vehicle_id"]
    ids = pd.Series(fcd_tracks.meta["sumo_ids"])
    f = f.assign(vehicle_id=numbers.reindex(ids.reindex(f["vehicle_id"]).to_numpy()).to_numpy())
    f = f[(f["frame"] >= 300) & f["x"].between(0.0, 500.0) & f["vehicle_id"].notna()]
    m = ours.tracks.data.merge(f, on=["vehicle_id", "frame"], suffixes=("", "_fcd"))
    assert len(m) > 0.95 * len(ours.tracks.data)
    for col in ("x", "y", "speed", "accel", "length", "width"):
        np.testing.assert_allclose(m[f"{col}_fcd"], m[col], atol=0.02, err_msg=col)
    assert (m["lane_fcd"] == m["lane"]).mean() > 0.999


def test_installed_sumo_is_the_one_locked_release() -> None:
    from analysis.simulation.release import EXPECTED_SUMO_RELEASE, installed_sumo_release

    found = installed_sumo_release()
    assert found.consistent, found.describe()
    assert found.release == EXPECTED_SUMO_RELEASE, found.describe()


def test_documented_command_regenerates_the_committed_sample(tmp_path: Path) -> None:
    from analysis.simulation.release import EXPECTED_SUMO_RELEASE
    from analysis.simulation.sample import (
        SAMPLE_MINUTES,
        SAMPLE_SEED,
        SAMPLE_TRAFFIC,
        SAMPLE_TRAFFIC_TYPES,
        read_traffic_meta,
    )

    # the sample names the release that wrote it; byte identity holds for that release only
    assert read_traffic_meta(SAMPLE_TRAFFIC)["sumo_release"] == EXPECTED_SUMO_RELEASE
    r = simulate_traffic(minutes=SAMPLE_MINUTES, seed=SAMPLE_SEED)
    assert r.sumo_release == EXPECTED_SUMO_RELEASE
    out, types = write_traffic(r.tracks, r.vehicles, tmp_path / "sample_traffic.txt.gz")
    assert _sha(out) == _sha(SAMPLE_TRAFFIC)
    assert _sha(types) == _sha(SAMPLE_TRAFFIC_TYPES)


def test_on_step_hook_drives_a_placed_ego(tmp_path: Path) -> None:
    files = write_scenario(
        tmp_path,
        demand_vphpl=100.0,
        end_s=8.0,
        seed=1,
        extra_vehicles=[PlacedVehicle("ego", "ego", depart_s=1.0, lane=3, x_m=10.0, speed=25.0)],
    )
    seen: list[float] = []

    def planner(sumo: object, t: float) -> None:
        # an external controller: hold the ego at 15 m/s once it is on the road
        if "ego" in sumo.vehicle.getIDList():  # type: ignore[attr-defined]
            sumo.vehicle.setSpeed("ego", 15.0)  # type: ignore[attr-defined]
            seen.append(t)

    result = run_scenario(files, record_from_s=1.0, record_to_s=8.0, on_step=planner)
    assert seen[0] == pytest.approx(1.0)
    ego_id = result.vehicles.set_index("sumo_id").loc["ego", "vehicle_id"]
    d = result.tracks.data
    ego = d[d["vehicle_id"] == ego_id]
    # the ego brakes from 25 to 15 m/s (at most decel 4.5 m/s² -> about 2.2 s), then holds
    assert ego["speed"].iloc[0] == pytest.approx(25.0, abs=0.5)
    assert ego.loc[ego["frame"] >= 50, "speed"].to_numpy() == pytest.approx(15.0, abs=0.01)
