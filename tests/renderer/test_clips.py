"""End to end on hand-made traffic: clips decode as promised, the target stays put, the
manifest matches its schema and the trajectory core, reruns skip finished clips."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pandas as pd
import pytest
from clipfactory import box_centre, decode, red_mask, top_level_boxes

from analysis.features import compute_features
from analysis.keys import FEATURE_SETS
from analysis.tracks import Tracks
from renderer.clips import ClipsSettings, RenderSettings, plan_clips, render_clips
from renderer.manifest import SCHEMA_PATH
from renderer.select import SelectionError

SECONDS, FPS, SIZE = 3.0, 30, (320, 180)


@pytest.fixture(scope="module")
def rendered(traffic_tracks: Tracks, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("clips")
    # Two worker processes: the parallel path is the one users run.
    settings = ClipsSettings.of(n=4, seconds=SECONDS, fps=FPS, size=SIZE, workers=2, seed=0)
    return render_clips([traffic_tracks], out, settings)


def clips_of(manifest_path: Path) -> list[dict]:
    return json.loads(manifest_path.read_text())["clips"]


def test_every_clip_is_h264_yuv420p_with_w_times_fps_frames(rendered: Path) -> None:
    clips = clips_of(rendered)
    assert len(clips) == 4
    for clip in clips:
        video = decode(rendered.parent / clip["video"])
        assert video["codec"] == "h264" and video["pix_fmt"] == "yuv420p"
        assert (video["width"], video["height"]) == SIZE
        assert abs(len(video["frames"]) - SECONDS * FPS) <= 1
        assert top_level_boxes(rendered.parent / clip["video"]).index("moov") < top_level_boxes(
            rendered.parent / clip["video"]
        ).index("mdat")


def test_red_target_stays_within_2_px_of_its_manifest_pixel_in_every_frame(
    rendered: Path,
) -> None:
    ppm = json.loads(rendered.read_text())["renderer"]["settings"]["px_per_m"]
    for clip in clips_of(rendered):
        frames = decode(rendered.parent / clip["video"])["frames"]
        points = np.array([box_centre(red_mask(f)) for f in frames])
        assert np.isfinite(points).all()  # red in every frame
        assert np.abs(points - clip["target_px"]).max() <= 2.0
        # A third of the way in from the left: twice as much road ahead as behind.
        assert clip["target_px"][0] == pytest.approx((SIZE[0] - 1) / 3, abs=0.125)
        # The red area is one car's worth, not a smear: 4.5 m x 1.8 m less the windscreen.
        areas = [int(red_mask(f).sum()) for f in frames]
        car = 4.5 * 1.8 * ppm**2
        assert 0.7 * car < min(areas) <= max(areas) < 1.05 * car


def test_poster_is_the_first_frame(rendered: Path) -> None:
    for clip in clips_of(rendered):
        poster = cv2.imread(str(rendered.parent / clip["poster"]))
        assert poster is not None and poster.shape == (SIZE[1], SIZE[0], 3)
        first = decode(rendered.parent / clip["video"])["frames"][0]
        assert np.abs(poster.astype(int) - first.astype(int)).mean() < 4.0


def test_manifest_validates_against_the_committed_schema(
    rendered: Path, traffic_tracks: Tracks
) -> None:
    manifest = json.loads(rendered.read_text())
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator(schema).validate(manifest)
    settings = manifest["renderer"]["settings"]
    # 180 px high: fitting the 3-lane road would be 10 px/m, so the floor of 16 px/m holds.
    assert settings["px_per_m"] == 16.0 and settings["seconds"] == SECONDS
    source = Path(traffic_tracks.source)
    sha = hashlib.sha256(source.read_bytes()).hexdigest()
    for clip in manifest["clips"]:
        assert clip["source"] == source.name and clip["source_sha256"] == sha
        assert clip["end_frame"] - clip["start_frame"] + 1 == SECONDS * 10
        assert clip["duration_s"] == SECONDS and clip["fps"] == FPS
        assert (rendered.parent / clip["video"]).is_file()
    broken = json.loads(rendered.read_text())
    del broken["clips"][0]["features"]["v_avg"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(schema).validate(broken)


def test_manifest_features_equal_compute_features_on_the_same_window(
    rendered: Path, traffic_tracks: Tracks
) -> None:
    for clip in clips_of(rendered):
        window = pd.DataFrame(
            {
                "vehicle_id": [clip["vehicle_id"]],
                "start_frame": [clip["start_frame"]],
                "end_frame": [clip["end_frame"]],
            }
        )
        # The extended set, so a study can be fitted on either set (its first ten are the paper's).
        expected = compute_features(traffic_tracks, windows=window, feature_set="extended").iloc[0]
        assert set(clip["features"]) == set(FEATURE_SETS["extended"])
        for key in FEATURE_SETS["extended"]:
            got = clip["features"][key]
            if math.isnan(expected[key]):
                assert got is None, key
            else:
                assert got == pytest.approx(float(expected[key]), rel=1e-12, abs=1e-12), key


def test_rerun_skips_finished_clips_and_redoes_missing_ones(
    rendered: Path, traffic_tracks: Tracks
) -> None:
    out = rendered.parent
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mp4")}
    events: list[tuple[str, bool]] = []

    def rerender() -> None:
        render_clips(
            [traffic_tracks],
            out,
            ClipsSettings.of(n=4, seconds=SECONDS, fps=FPS, size=SIZE, workers=1, seed=0),
            on_progress=lambda done, total, cid, skipped: events.append((cid, skipped)),
        )

    rerender()
    assert len(events) == 4 and all(skipped for _, skipped in events)
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.mp4")} == before

    # A clip whose video is gone (or only a crashed run's temporary file remains) is redone.
    victim = clips_of(rendered)[0]
    (out / victim["video"]).unlink()
    (out / f".{victim['video']}.12345.part").write_bytes(b"half a file")
    events.clear()
    rerender()
    redone = [cid for cid, skipped in events if not skipped]
    assert redone == [victim["clip_id"]]
    assert len(decode(out / victim["video"])["frames"]) == SECONDS * FPS


def test_changed_pixel_settings_rerender_instead_of_skipping(
    traffic_tracks: Tracks, tmp_path: Path
) -> None:
    kwargs = {"n": 1, "seconds": 2.0, "fps": FPS, "workers": 1, "seed": 0}
    render_clips([traffic_tracks], tmp_path, ClipsSettings.of(size=(160, 96), **kwargs))
    events: list[bool] = []
    path = render_clips(
        [traffic_tracks],
        tmp_path,
        ClipsSettings.of(size=(192, 108), **kwargs),
        on_progress=lambda d, t, c, skipped: events.append(skipped),
    )
    assert events == [False]
    clip = clips_of(path)[0]
    assert decode(tmp_path / clip["video"])["width"] == 192


def test_selection_modes(traffic_tracks: Tracks) -> None:
    from renderer.clips import RenderSettings

    settings = RenderSettings(seconds=SECONDS, fps=FPS, width=SIZE[0], height=SIZE[1])
    every = plan_clips([traffic_tracks], n=None, select="all", settings=settings)
    assert len(every.jobs) == every.n_candidates > 10
    some = plan_clips([traffic_tracks], select="ids:4,2", settings=settings)
    assert [j.vehicle_id for j in some.jobs] == [4, 2]
    with pytest.raises(SelectionError, match=r"\[77\]"):
        plan_clips([traffic_tracks], select="ids:2,77", settings=settings)
    with pytest.raises(SelectionError, match="--select"):
        plan_clips([traffic_tracks], select="fastest", settings=settings)
    long = RenderSettings(seconds=60.0, fps=FPS, width=SIZE[0], height=SIZE[1])
    with pytest.raises(SelectionError, match="shorter --seconds"):
        plan_clips([traffic_tracks], settings=long)


def test_diverse_plan_covers_the_quantiles_it_claims(traffic_tracks: Tracks) -> None:
    from renderer.clips import RenderSettings
    from renderer.road import road_from_tracks
    from renderer.select import STRATIFY_KEYS, candidate_windows

    settings = RenderSettings(seconds=SECONDS, fps=FPS, width=SIZE[0], height=SIZE[1])
    plan = plan_clips([traffic_tracks], n=5, select="diverse", seed=0, settings=settings)
    # The candidates recomputed here: same rule, same features.
    road = road_from_tracks(traffic_tracks)
    cands = candidate_windows(traffic_tracks, road, seconds=SECONDS, stride_s=SECONDS / 3)
    feats = compute_features(traffic_tracks, windows=cands)
    assert plan.n_candidates == len(cands)
    chosen = pd.DataFrame([j.features for j in plan.jobs], dtype=float)
    table = plan.spread.set_index("key")
    for key in STRATIFY_KEYS:
        values = feats[key].to_numpy()
        if not np.isfinite(values).any():
            assert table.loc[key, "bins"] == 0
            continue
        edges = np.quantile(values[np.isfinite(values)], np.linspace(0, 1, 6))
        cand_bins = set(np.clip(np.digitize(values[np.isfinite(values)], edges[1:-1]), 0, 4))
        got = chosen[key].to_numpy()
        got_bins = set(np.clip(np.digitize(got[np.isfinite(got)], edges[1:-1]), 0, 4))
        assert table.loc[key, "bins"] == len(cand_bins)
        assert table.loc[key, "covered"] == len(got_bins & cand_bins)


def test_clips_render_as_dask_tasks_on_a_local_cluster(
    traffic_tracks: Tracks, tmp_path: Path
) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        path = render_clips(
            [traffic_tracks],
            tmp_path,
            ClipsSettings.of(
                n=2,
                seconds=2.0,
                fps=FPS,
                size=(160, 96),
                seed=1,
                scheduler=cluster.scheduler_address,
            ),
        )
    clips = clips_of(path)
    assert len(clips) == 2
    for clip in clips:
        video = decode(tmp_path / clip["video"])
        assert video["codec"] == "h264" and len(video["frames"]) == 2 * FPS
        assert (tmp_path / clip["poster"]).is_file()


def test_two_files_with_the_same_name_get_distinct_clip_ids(
    traffic_tracks: Tracks, tmp_path: Path
) -> None:
    from renderer.clips import RenderSettings

    twin = Tracks(
        data=traffic_tracks.data,
        fps=traffic_tracks.fps,
        source=str(tmp_path / "other" / Path(traffic_tracks.source).name),
        has_lateral=traffic_tracks.has_lateral,
        has_size=traffic_tracks.has_size,
    )
    settings = RenderSettings(seconds=SECONDS, fps=FPS, width=SIZE[0], height=SIZE[1])
    plan = plan_clips([traffic_tracks, twin], select="ids:4", settings=settings)
    ids = [j.clip_id for j in plan.jobs]
    assert len(ids) == 2 and len(set(ids)) == 2


def test_real_ngsim_clip_without_lateral_or_size_data(ngsim_csv: Path, tmp_path: Path) -> None:
    from analysis.readers import read_tracks

    (tracks,) = read_tracks(ngsim_csv)
    assert not tracks.has_lateral and not tracks.has_size
    path = render_clips(
        [tracks],
        tmp_path,
        ClipsSettings(
            n=1,
            select="all",
            workers=1,
            pixels=RenderSettings(seconds=3.0, fps=FPS, width=SIZE[0], height=SIZE[1]),
        ),
    )
    (clip,) = clips_of(path)
    assert clip["features"]["j_l"] is None and clip["features"]["s_center"] is None
    frames = decode(tmp_path / clip["video"])["frames"]
    assert len(frames) == 3 * FPS
    points = np.array([box_centre(red_mask(f)) for f in frames])
    assert np.abs(points - clip["target_px"]).max() <= 2.0
    settings = json.loads(path.read_text())["renderer"]["settings"]
    assert settings["roads"][0]["lanes"] == 6 and settings["roads"][0]["lane_width"] == 3.7


def test_clips_settings_from_the_command_lines_terms() -> None:
    """``ClipsSettings.of`` maps size and scale onto the pixel settings; a given scale turns the
    study's own scale off, none keeps it on; the object is frozen."""
    given = ClipsSettings.of(size=(320, 180), px_per_m=12.0, fps=25, seconds=4.0, n=3, seed=7)
    assert (given.pixels.width, given.pixels.height, given.pixels.px_per_m) == (320, 180, 12.0)
    assert (given.pixels.fps, given.pixels.seconds, given.n, given.seed) == (25, 4.0, 3, 7)
    assert given.study_scale is False
    default = ClipsSettings.of()
    assert default.study_scale is True and default == ClipsSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        default.n = 5  # type: ignore[misc]
    with pytest.raises(ValueError, match="fps"):
        ClipsSettings.of(fps=0)
