"""Camera transform, road inference and the 10 Hz -> 30 fps resampling, on analytic inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from clipfactory import LANE_WIDTH, SECTION_END, traffic

from analysis.road import DEFAULT_VEHICLE_LENGTH
from analysis.tracks import from_frame
from renderer.camera import Camera
from renderer.interpolate import interpolate_motion
from renderer.poses import row_poses
from renderer.road import RoadSection, lane_centres, road_from_tracks


def test_camera_followed_point_maps_to_anchor_and_round_trips() -> None:
    cam = Camera(960, 540, 8.0)
    u, v = cam.to_pixels(123.4, 5.6, 123.4, 5.6)
    assert (u, v) == cam.anchor_px == (479.5, 269.5)
    # 10 m ahead and one lane to the right: 80 px right, 29.6 px down.
    u, v = cam.to_pixels(133.4, 5.6 + 3.7, 123.4, 5.6)
    assert u == pytest.approx(559.5) and v == pytest.approx(299.1)
    x, y = cam.to_road(u, v, 123.4, 5.6)
    assert (x, y) == (pytest.approx(133.4), pytest.approx(9.3))
    assert cam.view_x_range(0.0) == (pytest.approx(-60.0), pytest.approx(60.0))


def test_camera_rejects_odd_size() -> None:
    with pytest.raises(ValueError, match="even"):
        Camera(961, 540, 8.0)


def test_road_from_handmade_traffic() -> None:
    road = road_from_tracks(traffic())
    assert road.lanes == 3
    assert road.lane_width == pytest.approx(LANE_WIDTH, abs=0.05)
    # Vehicles enter at x = 0 (first sample within one step of 0) and leave when the front
    # passes SECTION_END, so the rear is then about one length short of it.
    assert 0.0 <= road.x_start < 3.0
    assert SECTION_END - 13.0 < road.x_end <= SECTION_END - DEFAULT_VEHICLE_LENGTH + 1.0


def test_road_without_lateral_data_uses_default_lane_width() -> None:
    df = traffic().data.copy()
    df["y"] = 0.0
    tracks = from_frame(df, fps=10.0, source="no-lateral")
    assert not tracks.has_lateral
    road = road_from_tracks(tracks)
    assert road.lane_width == 3.7 and road.lanes == 3
    poses = row_poses(tracks, road)
    # Cars sit on lane centres (away from lane changes) and point along the road there.
    steady = tracks.data["vehicle_id"].isin([1, 2, 3])
    assert np.allclose(poses.loc[steady, "cy"], (tracks.data.loc[steady, "lane"] - 0.5) * 3.7)
    assert np.allclose(poses.loc[steady, "heading"], 0.0)


def test_pose_centre_is_half_a_length_behind_the_front_bumper() -> None:
    tracks = traffic()
    poses = row_poses(tracks, road_from_tracks(tracks))
    v4 = tracks.data["vehicle_id"] == 4  # straight, 12 m long
    assert np.allclose(poses.loc[v4, "cx"], tracks.data.loc[v4, "x"] - 6.0)
    assert np.allclose(poses.loc[v4, "heading"], 0.0, atol=1e-9)


def test_interpolation_of_linear_motion_is_exact_at_30_fps() -> None:
    # x = 20 t sampled at 10 Hz, frames 0..10; output frames k at t = k / 30.
    frame = np.arange(11)
    x = 20.0 * frame / 10
    m = interpolate_motion(
        np.ones(11, int),
        frame,
        x,
        np.full(11, 5.0),
        np.zeros(11),
        np.full(11, 4.5),
        np.full(11, 1.8),
        start_frame=0,
        n_out=31,
        fps_in=10.0,
        fps_out=30.0,
    )
    assert m.visible.all()
    assert np.allclose(m.cx[:, 0], 20.0 * np.arange(31) / 30)
    assert np.allclose(m.cy, 5.0) and m.length[0] == 4.5


def test_interpolation_draws_a_vehicle_only_within_its_recorded_frames() -> None:
    # Vehicle 2 is recorded at frames 3..6 only.
    vid = np.r_[np.ones(11, int), np.full(4, 2)]
    frame = np.r_[np.arange(11), np.arange(3, 7)]
    x = frame.astype(float)
    z = np.zeros(len(vid))
    m = interpolate_motion(
        vid, frame, x, z, z, z + 4.5, z + 1.8, start_frame=0, n_out=31, fps_in=10.0, fps_out=30.0
    )
    col = m.index_of(2)
    t = np.arange(31) / 3  # output time in track frames
    assert np.array_equal(m.visible[:, col], (t >= 3) & (t <= 6 + 1e-9))
    assert np.isnan(m.cx[~m.visible[:, col], col]).all()


def test_interpolation_takes_the_short_way_round_for_heading() -> None:
    frame = np.arange(2)
    h = np.array([np.pi - 0.1, -np.pi + 0.1])
    z = np.zeros(2)
    m = interpolate_motion(
        np.ones(2, int),
        frame,
        z,
        z,
        h,
        z + 4.5,
        z + 1.8,
        start_frame=0,
        n_out=4,
        fps_in=10.0,
        fps_out=30.0,
    )
    assert np.allclose(np.cos(m.heading[:3, 0]), -np.cos([0.1, 0.1 / 3, -0.1 / 3]), atol=1e-3)


def test_road_geometry_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="lanes"):
        RoadSection(lanes=0, lane_width=3.7)
    with pytest.raises(ValueError, match="lane_width"):
        RoadSection(lanes=2, lane_width=0.0)
    with pytest.raises(ValueError, match="x_end"):
        RoadSection(lanes=2, lane_width=3.7, x_start=10.0, x_end=5.0)


def test_road_lines_and_lane_centres_sit_at_multiples_of_the_lane_width() -> None:
    road = RoadSection(lanes=3, lane_width=3.5)
    assert road.width == pytest.approx(10.5)
    assert np.allclose(road.edges, [0.0, 10.5])
    assert np.allclose(road.lane_lines, [3.5, 7.0])
    # Lanes 1..3 on their centres; a ramp lane (5) one lane outside the right edge, not two.
    assert np.allclose(lane_centres(road, np.array([1, 2, 3, 5])), [1.75, 5.25, 8.75, 12.25])


def test_lane_change_without_lateral_data_is_drawn_as_a_ramp() -> None:
    # One car, lane 1 for 5 s then lane 2; no lateral data (y = 0 everywhere).
    frame = np.arange(100)
    df = pd.DataFrame(
        {
            "vehicle_id": 1,
            "frame": frame,
            "x": 20.0 * frame / 10,
            "y": 0.0,
            "speed": 20.0,
            "accel": 0.0,
            "lane": np.where(frame < 50, 1, 2),
            "length": 0.0,
            "width": 0.0,
            "preceding": 0,
            "following": 0,
        }
    )
    tracks = from_frame(df, fps=10.0, source="lane-change")
    road = RoadSection(lanes=2, lane_width=3.7)
    poses = row_poses(tracks, road, lane_change_s=3.0)
    # back to the front bumper, where the lane centre is: half the default length
    cy = poses["cy"].to_numpy() + 2.4 * np.sin(poses["heading"].to_numpy())
    # Lane centres 1.85 m and 5.55 m; the 3 s moving average ramps between them from
    # frame 35 to frame 64, monotonically, and the heading turns right (positive) meanwhile.
    assert np.allclose(cy[:35], 1.85) and np.allclose(cy[65:], 5.55)
    assert (np.diff(cy) >= -1e-12).all()
    assert (poses["heading"].to_numpy()[40:60] > 0).all()
    assert np.allclose(poses["length"], 4.8) and np.allclose(poses["width"], 1.9)
