"""Regenerate docs/figures/clip_frame.png and clip_frame_before.png (docs/renderer.md).

The same moment of the same target of the committed sample traffic, drawn twice by the
renderer's own painter: with the framing `tdbm render` uses now (the study scale from the
widest road, the target a third in from the left on the row that centres the road, a
windscreen on every vehicle), and with the framing it used before (8 px/m, the target at the
frame centre, plain rectangles). Run: .venv/bin/python docs/figures/make_clip_frames.py
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import pandas as pd

from analysis.readers import read_tracks
from renderer.clips import RenderSettings, clip_frames, plan_clips
from renderer.draw import Style
from renderer.framing import study_px_per_m
from renderer.poses import row_poses

HERE = Path(__file__).resolve().parent
SAMPLE = HERE.parents[1] / "analysis" / "data" / "sample_traffic.txt.gz"
TARGET = 474  # a driver of the weaving type among five others (sample_traffic.types.csv)
FRAME = 90  # output frame (3 s into the clip)


def main() -> None:
    (tracks,) = read_tracks(SAMPLE)
    types = pd.read_csv(SAMPLE.with_name("sample_traffic.types.csv")).set_index("vehicle_id")
    plan = plan_clips([tracks], select=f"ids:{TARGET}", settings=RenderSettings(seconds=6.0))
    (job,) = plan.jobs
    road = plan.roads[0]
    poses = row_poses(tracks, road)
    arrays = {c: poses[c].to_numpy() for c in poses.columns}
    now = RenderSettings(seconds=6.0, px_per_m=study_px_per_m([road], 540, verge_m=1.5))
    before = dataclasses.replace(
        now, px_per_m=8.0, style=dataclasses.replace(Style(), heading_marks=False)
    )
    for name, settings, anchor in (
        ("clip_frame.png", now, None),
        ("clip_frame_before.png", before, ((960 - 1) / 2, (540 - 1) / 2)),
    ):
        frames = clip_frames(
            arrays,
            road,
            target=job.vehicle_id,
            start_frame=job.start_frame,
            fps_in=tracks.fps,
            settings=settings,
            anchor=anchor,
        )
        for k, image in enumerate(frames):
            if k == FRAME:
                cv2.imwrite(str(HERE / name), image)
                break
        print(
            f"{name}: {settings.px_per_m:g} px/m, target {job.clip_id} "
            f"({types.loc[TARGET, 'driver_type']})"
        )


if __name__ == "__main__":
    main()
