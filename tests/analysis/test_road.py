"""The one road and vehicle vocabulary (analysis/road.py): hand values, edges, the place rule
at its boundaries, every road type built on it, the default sizes and the position convention."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis.navigation.planner import Ego, Neighbor, PlannerRoad
from analysis.road import (
    DEFAULT_BESIDE_BAND,
    DEFAULT_LANE_WIDTH,
    DEFAULT_VEHICLE_LENGTH,
    DEFAULT_VEHICLE_WIDTH,
    PLACE_AHEAD,
    PLACE_BEHIND,
    PLACE_BESIDE,
    Road,
    centre_to_front,
    front_to_centre,
)
from analysis.tracks import from_frame

W = 3.5  # [m] not the default, so a hard-coded 3.7 anywhere would show


def test_lane_centre_hand_values() -> None:
    road = Road(lanes=4, lane_width=W)
    assert float(road.lane_centre(1)) == W / 2
    assert float(road.lane_centre(3)) == 2.5 * W
    np.testing.assert_array_equal(road.lane_centre(np.array([1, 2, 4])), [1.75, 5.25, 12.25])
    # a ramp lane beyond the right edge is one lane further out, not clipped
    assert float(road.lane_centre(5)) == 4.5 * W


def test_lane_of_edges_and_clipping() -> None:
    road = Road(lanes=3, lane_width=W)
    y = np.array([0.0, W - 1e-9, W, 1.5 * W, 2 * W, 3 * W - 1e-9, 3 * W, 50.0, -0.01, -20.0])
    #            a line belongs to the lane on its right; off the road: the nearest edge lane
    np.testing.assert_array_equal(road.lane_of(y), [1, 1, 2, 2, 3, 3, 3, 3, 1, 1])
    assert road.lane_of(np.float64(4.0)).dtype == np.int64
    # round trip: the centre of every lane is in that lane
    lanes = np.arange(1, 4)
    np.testing.assert_array_equal(road.lane_of(road.lane_centre(lanes)), lanes)


def test_relative_place_cases_and_boundaries() -> None:
    road = Road(lanes=3, lane_width=W)
    half, band = W / 2, DEFAULT_BESIDE_BAND
    eps = 1e-9
    cases = [  # (dx, dy, place)
        (10.0, 0.0, PLACE_AHEAD),  # same lane, ahead
        (-10.0, 0.3, PLACE_BEHIND),  # same lane, behind
        (0.0, 0.0, PLACE_BEHIND),  # dx = 0 in the same lane: not ahead
        (2.0, W, PLACE_BESIDE),  # one lane to the right
        (-3.0, -W, PLACE_BESIDE),  # one lane to the left, a little behind
        (band, half, PLACE_BESIDE),  # both boundaries are inside "beside"
        (-band, -half, PLACE_BESIDE),
        (band + eps, W, PLACE_AHEAD),  # just beyond the band: ahead/behind by dx
        (-band - eps, W, PLACE_BEHIND),
        (1.0, half - eps, PLACE_AHEAD),  # less than half a lane over: same lane
        (-1.0, -(half - eps), PLACE_BEHIND),
        (20.0, 2 * W, PLACE_AHEAD),  # two lanes over but far along
    ]
    dx, dy, want = (np.array(c) for c in zip(*cases, strict=True))
    np.testing.assert_array_equal(road.relative_place(dx, dy), want)
    # the band is a parameter, the half lane follows the road's lane width
    assert int(road.relative_place(7.0, W, beside_band=8.0)) == PLACE_BESIDE
    assert int(Road(lanes=3, lane_width=4.0).relative_place(1.0, 1.9)) == PLACE_AHEAD
    assert int(Road(lanes=3, lane_width=3.7).relative_place(1.0, 1.9)) == PLACE_BESIDE


def test_road_checks_its_arguments_by_name() -> None:
    with pytest.raises(ValueError, match="`lanes`"):
        Road(lanes=0)
    with pytest.raises(ValueError, match="`lanes`"):
        Road(lanes=2.5)  # type: ignore[arg-type]
    for bad in (0.0, -3.7, math.nan, math.inf):
        with pytest.raises(ValueError, match="`lane_width`"):
            Road(lanes=2, lane_width=bad)
    road = Road(lanes=3)
    assert road.lane_width == DEFAULT_LANE_WIDTH == 3.7
    assert road.width == pytest.approx(11.1)
    np.testing.assert_allclose(road.lane_lines, [3.7, 7.4])
    np.testing.assert_allclose(road.edges, [0.0, 11.1])


def test_every_road_type_extends_the_one_road() -> None:
    """The planner's, the renderer's, SUMO's and the simulated freeway's roads are Roads: the
    same rules, the same names (``lanes``, ``lane_width``)."""
    pytest.importorskip("cv2")
    from analysis.simulation.scenario import FreewayLayout
    from analysis.sumo_geometry import SumoRoad
    from renderer.road import RoadSection

    roads = [
        PlannerRoad(lanes=3, lane_width=W, speed_limit=30.0, route_lane=2),
        RoadSection(lanes=3, lane_width=W, x_start=10.0, x_end=400.0),
        SumoRoad(lanes=3, lane_width=W, origin_x=0.0, origin_y=0.0, angle_deg=90.0, length_m=1.0),
        FreewayLayout(lanes=3, lane_width=W),
    ]
    for road in roads:
        assert isinstance(road, Road)
        assert (road.lanes, road.lane_width) == (3, W)
        assert float(road.lane_centre(2)) == 1.5 * W
        np.testing.assert_array_equal(road.lane_of([0.1, 4.0, 99.0]), [1, 2, 3])
        assert int(road.relative_place(2.0, W)) == PLACE_BESIDE
    section = roads[1]
    assert (section.x_start, section.x_end) == (10.0, 400.0)
    with pytest.raises(ValueError, match="`x_end`"):
        RoadSection(lanes=3, x_start=5.0, x_end=5.0)
    with pytest.raises(ValueError, match="`lanes`"):
        RoadSection(lanes=0, x_start=0.0, x_end=5.0)
    with pytest.raises(ValueError, match="`route_lane`"):
        PlannerRoad(lanes=3, route_lane=4)
    assert FreewayLayout().lanes == 5 and FreewayLayout().lane_width == DEFAULT_LANE_WIDTH


def test_one_default_vehicle_size_everywhere() -> None:
    """Planner, API, simulation and renderer fall back on the same passenger car."""
    pytest.importorskip("cv2")
    from analysis.simulation.drivers import DRIVER_TYPES
    from app.schemas.planner import EgoIn, NeighborIn
    from renderer.road import display_sizes

    size = (DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH)
    assert size == (4.8, 1.9)
    assert (Ego(x=0, y=0, speed=0).length, Ego(x=0, y=0, speed=0).width) == size
    assert (Neighbor(id="a", x=0, y=0, speed=0).length, Neighbor("a", 0, 0, 0).width) == size
    ego_in = EgoIn(x=0, y=1.85, speed=20)
    nb_in = NeighborIn(id=1, x=0, y=1.85, speed=20)
    assert (ego_in.length, ego_in.width) == (nb_in.length, nb_in.width) == size
    assert all((t.length, t.width) == size for t in DRIVER_TYPES.values())
    unsized = from_frame(
        pd.DataFrame({
            "vehicle_id": [1, 1], "frame": [0, 1], "x": [0.0, 2.0], "y": [1.85, 1.85],
            "speed": [20.0, 20.0], "accel": 0.0, "lane": 1, "length": 0.0, "width": 0.0,
            "preceding": 0, "following": 0,
        }),
        fps=10.0,
        source="unsized",
    )  # fmt: skip
    length, width = display_sizes(unsized)
    assert length.tolist() == [4.8, 4.8] and width.tolist() == [1.9, 1.9]


def test_front_to_centre_hand_values() -> None:
    # along the road: half a length behind the front bumper, y unchanged
    cx, cy = front_to_centre(10.0, 5.55, 4.0)
    assert (float(cx), float(cy)) == (8.0, 5.55)
    cx, cy = front_to_centre(np.array([10.0, 0.0]), 1.85, np.array([4.0, 5.0]))
    np.testing.assert_array_equal(cx, [8.0, -2.5])
    np.testing.assert_array_equal(cy, [1.85, 1.85])
    # heading +90° (towards +y): the centre is half a length towards -y
    cx, cy = front_to_centre(10.0, 5.0, 4.0, math.pi / 2)
    assert float(cx) == pytest.approx(10.0) and float(cy) == pytest.approx(3.0)
    # 30°: (2 cos 30°, 2 sin 30°) back
    cx, cy = front_to_centre(0.0, 0.0, 4.0, math.radians(30))
    assert float(cx) == pytest.approx(-math.sqrt(3)) and float(cy) == pytest.approx(-1.0)
    fx, fy = centre_to_front(8.0, 5.55, 4.0)
    assert (float(fx), float(fy)) == (10.0, 5.55)


def test_position_convention_round_trip() -> None:
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-500, 500, 200), rng.uniform(0, 20, 200)
    length, heading = rng.uniform(3.0, 18.0, 200), rng.uniform(-np.pi, np.pi, 200)
    for h in (heading, 0.0):
        cx, cy = front_to_centre(x, y, length, h)
        # the centre is half a length from the front bumper, whatever the heading
        np.testing.assert_allclose(np.hypot(x - cx, y - cy), length / 2, rtol=1e-12)
        fx, fy = centre_to_front(cx, cy, length, h)
        np.testing.assert_allclose(fx, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fy, y, rtol=0, atol=1e-9)
