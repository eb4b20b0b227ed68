"""Can a participant see the driver? Measured in the decoded pixels of a default clip.

A default 960×540 clip of a weaving driver of the committed sample traffic (five lanes of
3.7 m), decoded with PyAV: the red car is at least 60 px long, a 0.5 m lateral move is at least
8 px, the road fills most of the frame height, there is twice as much road ahead of the target
as behind it, and the car's windscreen shows which way it faces.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from clipfactory import box_centre, decode, red_mask

from analysis.readers import read_tracks
from renderer.clips import ClipsSettings, render_clips
from renderer.draw import Style
from renderer.framing import MAX_PX_PER_M, MIN_PX_PER_M, study_px_per_m, target_anchor
from renderer.poses import row_poses
from renderer.road import RoadSection, road_from_tracks

SAMPLE = Path(__file__).resolve().parents[2] / "analysis" / "data" / "sample_traffic.txt.gz"
WEAVER = 55  # a SUMO "weaving" driver (sample_traffic.types.csv), whole in view for 6 s
SECONDS = 6.0


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> dict:
    (tracks,) = read_tracks(SAMPLE)
    out = tmp_path_factory.mktemp("legible")
    manifest_path = render_clips(
        [tracks], out, ClipsSettings.of(n=1, select=f"ids:{WEAVER}", seconds=SECONDS, workers=1)
    )
    manifest = json.loads(manifest_path.read_text())
    (entry,) = manifest["clips"]
    video = decode(out / entry["video"])
    road = road_from_tracks(tracks)
    poses = row_poses(tracks, road)
    target = poses[
        (poses["vehicle_id"] == WEAVER)
        & poses["frame"].between(entry["start_frame"], entry["end_frame"])
    ].sort_values("frame")
    return {"entry": entry, "manifest": manifest, "video": video, "road": road, "target": target}


def solid_rows(image: np.ndarray) -> np.ndarray:
    """Rows where most pixels are marking white: the two solid road edges (the dashed lines
    are white in a quarter of a row, and the section edge may blank a part of the frame)."""
    white = (image.astype(int) >= 200).all(axis=2).mean(axis=1) >= 0.6
    rows = np.flatnonzero(white)
    groups = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
    return np.array([g.mean() for g in groups if len(g)])


def test_default_clip_is_960x540(clip: dict) -> None:
    video = clip["video"]
    assert (video["width"], video["height"]) == (960, 540)
    assert len(video["frames"]) == SECONDS * 30


def test_target_is_at_least_60_px_long_in_every_frame(clip: dict) -> None:
    lengths = []
    for frame in clip["video"]["frames"]:
        cols = np.flatnonzero(red_mask(frame).any(axis=0))
        lengths.append(cols.max() - cols.min() + 1)
    assert min(lengths) >= 60, min(lengths)


def test_half_a_metre_sideways_moves_the_picture_at_least_8_px(clip: dict) -> None:
    # The target is pinned, so its lateral moves show as the road moving around it. Every
    # third output frame is a track sample: there the target's centre y is known exactly.
    frames, target = clip["video"]["frames"], clip["target"]
    rows, ys = [], []
    for k in range(0, len(frames), 3):
        edges = solid_rows(frames[k])
        assert len(edges) == 2, (k, edges)  # both road edges in view in every frame
        rows.append(edges[0])
        ys.append(target["cy"].iloc[k // 3])
    ys, rows = np.array(ys), np.array(rows)
    assert ys.max() - ys.min() > 1.0  # the weaver does move sideways
    slope, intercept = np.polyfit(ys, rows, 1)  # [px/m]: the road edge moves opposite
    assert -slope * 0.5 >= 8.0
    assert np.abs(rows - (slope * ys + intercept)).max() <= 1.5  # a fixed scale, no drift
    # The edges are a road's width apart at the manifest's scale.
    ppm = clip["manifest"]["renderer"]["settings"]["px_per_m"]
    assert -slope == pytest.approx(ppm, rel=0.03)
    gap = np.diff(solid_rows(frames[0]))[0]
    assert gap == pytest.approx(clip["road"].width * ppm, abs=2.0)


def test_road_fills_most_of_the_frame_height(clip: dict) -> None:
    for frame in clip["video"]["frames"][::15]:
        pixels = frame[:, 400:560].astype(int)  # a band of columns beside the scale bar
        verge = np.array(Style().background)
        is_verge = (np.abs(pixels - verge) <= 15).all(axis=2).mean(axis=1) > 0.5
        assert 1 - is_verge.mean() >= 0.75, 1 - is_verge.mean()
        edges = solid_rows(frame)
        assert edges[1] - edges[0] >= 0.6 * frame.shape[0]


def test_more_road_ahead_of_the_target_than_behind(clip: dict) -> None:
    width = clip["video"]["width"]
    for frame in clip["video"]["frames"][::10]:
        u, _ = box_centre(red_mask(frame))
        assert width - u >= 1.9 * u  # columns ahead (travel is to the right) vs behind
        assert np.abs(np.array(box_centre(red_mask(frame))) - clip["entry"]["target_px"]).max() <= 2


def test_windscreen_marks_the_front_of_the_target(clip: dict) -> None:
    glass = np.array(Style().windscreen)
    for frame in clip["video"]["frames"][::10]:
        red = red_mask(frame)
        u, v = box_centre(red)
        cols = np.flatnonzero(red.any(axis=0))
        rows = np.flatnonzero(red.any(axis=1))
        car = frame[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1].astype(int)
        dark = (np.abs(car - glass) <= 25).all(axis=2)
        assert dark.sum() >= 100  # a visible patch, not a speck
        dark_cols = np.flatnonzero(dark.any(axis=0)) + cols.min()
        assert dark_cols.min() > u  # entirely in the front half: travel is to the right


def test_study_scale_is_chosen_from_the_widest_road_and_bounded() -> None:
    five, six = RoadSection(5, 3.7), RoadSection(6, 3.7)
    # 0.8 of 540 px over 5 x 3.7 m + two 1.5 m shoulders = 20.09 -> 20.0 (half-pixel steps).
    assert study_px_per_m([five], 540, verge_m=1.5) == 20.0
    # Two sites, one scale: the six-lane road decides (432 / 25.2 = 17.1 -> 17.0).
    assert study_px_per_m([five, six], 540, verge_m=1.5) == 17.0
    assert study_px_per_m([RoadSection(1, 3.7)], 540, verge_m=1.5) == MAX_PX_PER_M
    assert study_px_per_m([RoadSection(12, 3.7)], 540, verge_m=1.5) == MIN_PX_PER_M
    with pytest.raises(ValueError, match="roads"):
        study_px_per_m([], 540, verge_m=1.5)


def test_target_row_centres_the_road_for_a_car_in_any_lane() -> None:
    road = RoadSection(6, 3.7)  # 22.2 m: at 17 px/m it nearly fills 540 px
    for lane in (1, 3, 6):
        cy = np.full(10, (lane - 0.5) * 3.7) + np.linspace(-0.3, 0.3, 10)  # weaving about it
        u, v = target_anchor(road, cy, width=960, height=540, px_per_m=17.0, target_width_m=1.8)
        assert u == pytest.approx(959 / 3, abs=0.125)
        # Road centre row, with the target at its mean lateral position, is the middle row.
        centre_row = v + (road.width / 2 - cy.mean()) * 17.0
        assert centre_row == pytest.approx(269.5, abs=0.125), lane
    # A road far wider than the frame: the target stays whole inside the frame.
    wide = RoadSection(20, 3.7)
    _, v = target_anchor(
        wide, np.array([1.85]), width=960, height=540, px_per_m=17.0, target_width_m=1.8
    )
    assert v == pytest.approx(1.8 * 17 + 2, abs=0.25)
