"""One frame, drawn from rectangles worked out by hand: what is grey, red, white and where."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from clipfactory import SECTION_END, box_centre, red_mask, traffic

from renderer.camera import Camera
from renderer.clips import RenderSettings, clip_frames
from renderer.draw import Boxes, FramePainter, Style, box_corners
from renderer.poses import row_poses
from renderer.road import RoadSection, road_from_tracks

PPM = 8.0
CAM = Camera(480, 270, PPM)  # anchor (239.5, 134.5); view x +-30 m around the target
ROAD = RoadSection(lanes=3, lane_width=3.7, x_start=0.0, x_end=1000.0)
VIEW = (100.0, 5.55)  # target centre: lane 2


def grey_blobs(image: np.ndarray, min_area: int = 30) -> list[tuple[float, float, int]]:
    """(column, row, area) of connected regions of grey vehicles (185, 185, 185), their dark
    windscreens included: the centre of each region's bounding box, and its area [px]."""
    pixels = image.astype(int)
    grey = (np.abs(pixels - 185) <= 20).all(axis=2)
    grey |= (np.abs(pixels - np.array(Style().windscreen)) <= 20).all(axis=2)
    # The target's own windscreen is not a grey car: drop regions touching its red.
    near_red = cv2.dilate(red_mask(image).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(grey.astype(np.uint8), 8)
    # The box centre, not the centroid: the windscreen's blended rim is neither colour.
    x, y, w, h = (
        stats[:, k]
        for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
    )
    return [
        (
            float(x[i] + (w[i] - 1) / 2),
            float(y[i] + (h[i] - 1) / 2),
            int(stats[i, cv2.CC_STAT_AREA]),
        )
        for i in range(1, n)
        if stats[i, cv2.CC_STAT_AREA] >= min_area and not near_red[labels == i].any()
    ]


def white_row_groups(image: np.ndarray, min_share: float) -> list[float]:
    """Centre rows of runs of rows where at least ``min_share`` of pixels are marking white."""
    white = (image.astype(int) >= 215).all(axis=2).mean(axis=1) >= min_share
    rows = np.flatnonzero(white)
    groups = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
    return [float(g.mean()) for g in groups if len(g)]


def boxes(*specs: tuple[float, float, float]) -> Boxes:
    """Cars (4.5 m x 1.8 m) at (cx [m], cy [m], heading [rad])."""
    a = np.array(specs, dtype=float)
    n = len(a)
    return Boxes(a[:, 0], a[:, 1], np.full(n, 4.5), np.full(n, 1.8), a[:, 2])


def test_frame_shows_exactly_the_vehicles_inside_the_view() -> None:
    scene = boxes(
        (100.0, 5.55, 0.0),  # 0: target
        (120.0, 5.55, 0.0),  # 20 m ahead, same lane  -> u = 399.5, v = 134.5
        (85.0, 1.85, 0.0),  # 15 m behind, lane 1     -> u = 119.5, v = 104.9
        (75.0, 9.25, 0.0),  # 25 m behind, lane 3     -> u =  39.5, v = 164.1
        (110.0, 9.25, 0.1),  # rotated, lane 3         -> u = 319.5, v = 164.1
        (140.0, 9.25, 0.0),  # 40 m ahead: outside the 30 m half-view
        (45.0, 1.85, 0.0),  # 55 m behind: outside
    )
    image = FramePainter(ROAD, CAM).draw(*VIEW, scene, target=0)
    blobs = sorted(grey_blobs(image))
    expected = sorted([(399.5, 134.5), (119.5, 104.9), (39.5, 164.1), (319.5, 164.1)])
    assert len(blobs) == len(expected)
    for (u, v, area), (eu, ev) in zip(blobs, expected, strict=True):
        assert u == pytest.approx(eu, abs=0.5) and v == pytest.approx(ev, abs=0.5)
        # 4.5 m x 1.8 m at 8 px/m = 518 px (anti-aliased edges are partly grey).
        assert area == pytest.approx(4.5 * 1.8 * PPM**2, rel=0.15)
    assert box_centre(red_mask(image)) == (
        pytest.approx(239.5, abs=0.5),
        pytest.approx(134.5, abs=0.5),
    )


def test_rotated_rectangle_spans_its_true_extent() -> None:
    heading = 0.3
    image = FramePainter(ROAD, CAM).draw(*VIEW, boxes((100.0, 5.55, heading)), target=0)
    rows, cols = np.nonzero(red_mask(image))
    # Axis-aligned extent of a 4.5 x 1.8 m rectangle turned by 0.3 rad [px].
    ext_u = (4.5 * np.cos(heading) + 1.8 * np.sin(heading)) * PPM
    ext_v = (4.5 * np.sin(heading) + 1.8 * np.cos(heading)) * PPM
    # Anti-aliased edges add up to a pixel on each side.
    assert cols.max() - cols.min() + 1 == pytest.approx(ext_u, abs=2.0)
    assert rows.max() - rows.min() + 1 == pytest.approx(ext_v, abs=2.0)
    x, y = box_corners(boxes((100.0, 5.55, heading)))
    # The front corners are ahead (+x) and turned towards +y (the right-hand lanes: down).
    assert x[0, :2].mean() > 100.0 and y[0, :2].mean() > 5.55


def test_lane_lines_and_edges_sit_at_the_expected_rows() -> None:
    painter = FramePainter(ROAD, CAM)
    # Rows above the scale bar (bottom left) only.
    image = painter.draw(*VIEW, boxes((100.0, 5.55, 0.0)), target=0)[:200]
    # Row of lateral position y: 134.5 + (y - 5.55) * 8.
    edges = [134.5 + (y - 5.55) * PPM for y in (0.0, 11.1)]  # 90.1, 178.9
    lines = [134.5 + (y - 5.55) * PPM for y in (3.7, 7.4)]  # 119.7, 149.3
    solid = white_row_groups(image, 0.9)
    assert solid == [pytest.approx(r, abs=1.0) for r in edges]
    # Dashes: 3 m of every 12 m, so about a quarter of the row is white.
    dashed = [r for r in white_row_groups(image, 0.15) if min(abs(r - e) for e in edges) > 2]
    assert dashed == [pytest.approx(r, abs=1.0) for r in lines]
    assert np.allclose(painter.road_rows(5.55)["lane_lines"], lines)


def test_dashes_move_with_the_road() -> None:
    painter = FramePainter(ROAD, CAM)
    row = int(round(134.5 + (3.7 - 5.55) * PPM))
    a = painter.draw(100.0, 5.55, boxes((100.0, 5.55, 0.0)), target=0)[row].copy()
    b = painter.draw(101.5, 5.55, boxes((101.5, 5.55, 0.0)), target=0)[row].copy()
    # Following the target 1.5 m further, the road (and its dashes) is 12 px further left.
    assert np.array_equal(b[50:400], a[62:412])
    assert not np.array_equal(b[50:400], a[50:400])


def test_nothing_is_drawn_outside_the_recorded_section() -> None:
    road = RoadSection(lanes=3, lane_width=3.7, x_start=90.0, x_end=1000.0)
    style = Style()
    image = FramePainter(road, CAM, style).draw(
        *VIEW, boxes((100.0, 5.55, 0.0), (85.0, 1.85, 0.0), (91.0, 9.25, 0.0)), target=0
    )
    # x = 90 m is column 239.5 - 80 = 159.5: columns 0..159 show the off-section colour only
    # (the scale bar aside), the car at 85 m is not drawn and the one at 91 m is cut at the edge.
    left = image[:200, :160]
    assert (left == np.array(style.off_section, np.uint8)).all()
    blobs = grey_blobs(image)
    assert len(blobs) == 1
    u, _, area = blobs[0]
    assert u > 159.5 and area < 0.8 * 4.5 * 1.8 * PPM**2


def test_scale_bar_is_ten_metres_long() -> None:
    image = FramePainter(ROAD, CAM).draw(*VIEW, boxes((100.0, 5.55, 0.0)), target=0)
    bottom = image[200:, :200]
    cols = np.flatnonzero((bottom.astype(int) >= 215).all(axis=2).any(axis=0))
    assert cols.max() - cols.min() == pytest.approx(10 * PPM, abs=1)


def test_clip_frame_of_handmade_traffic_shows_the_vehicles_recorded_in_view() -> None:
    # The traffic is analytic: vehicle i has front bumper x = x0 + v t, recorded while
    # 0 <= x <= SECTION_END. A vehicle is drawn at output time t only if recorded at the two
    # samples around t, and is seen whole if its body is inside the view and the section.
    tracks = traffic()
    road = road_from_tracks(tracks)
    poses = row_poses(tracks, road)
    settings = RenderSettings(seconds=3.0, fps=30, width=480, height=270, px_per_m=PPM)
    arrays = {c: poses[c].to_numpy() for c in poses.columns}
    target, start = 1, 100  # vehicle 1: x = 60 + 20 t, lane 2
    specs = {
        v: (x0, sp, ln)
        for v, x0, sp, ln in (
            (2, 95.0, 19.0, 2),
            (3, 30.0, 24.0, 1),
            (4, 150.0, 18.0, 3),
            (6, -40.0, 26.0, 2),
            (7, -100.0, 27.0, 3),
            (8, 200.0, 17.0, 1),
            (9, -160.0, 25.0, 1),
            (10, -220.0, 23.0, 2),
            (11, 250.0, 21.0, 2),
            (12, -300.0, 28.0, 3),
            (13, 120.0, 16.0, 1),
            (5, 10.0, 22.0, 1),
            (14, -260.0, 20.0, 3),
        )
    }  # every vehicle but the target (see clipfactory.traffic)
    lengths = tracks.data.groupby("vehicle_id")["length"].first()
    checked = 0
    # The target pinned at the frame centre, so the view is +-30 m around it.
    frames = clip_frames(
        arrays,
        road,
        target=target,
        start_frame=start,
        fps_in=10.0,
        settings=settings,
        anchor=(239.5, 134.5),
    )
    for k, image in enumerate(frames):
        t = (start + k / 3) / 10.0
        t0, t1 = np.floor(t * 10 + 1e-9) / 10, np.ceil(t * 10 - 1e-9) / 10
        view_x = 60 + 20 * t - 2.25
        whole, cut = 0, False
        for v, (x0, sp, _) in specs.items():
            if not (x0 + sp * t0 >= 0 and x0 + sp * t1 <= SECTION_END):
                continue  # not recorded now: must not be drawn
            front = x0 + sp * t
            rear = front - lengths[v]
            lo, hi = max(view_x - 30.0, road.x_start), min(view_x + 30.0, road.x_end)
            if lo + 0.2 < rear and front < hi - 0.2:
                whole += 1
            elif rear < hi + 0.2 and front > lo - 0.2:
                cut = True  # partly visible: a blob, but not a whole car
        if cut or k % 3:
            continue
        checked += 1
        blobs = grey_blobs(image[:200])
        assert len(blobs) == whole, (k, whole, blobs)
        assert box_centre(red_mask(image)) == (
            pytest.approx(239.5, abs=0.5),
            pytest.approx(134.5, abs=0.5),
        )
    assert checked >= 5, checked
