"""Benchmark: clip rendering end to end (draw + colour conversion + x264) against a plain loop.

    .venv/bin/python bench/render.py [--clips 3] [--seconds 15] [--size 960x540] [--workers K]

On windows of the committed sample traffic (``analysis/data/sample_traffic.txt.gz``) it prints,
in output frames per second:

* the product path on one core (one process, x264 ``threads=1``): draw + convert + encode;
* the same split into its stages (draw only; BGR->I420 only; x264 only on pre-converted
  frames), which says what bounds it;
* a plain reference loop on the same windows and encoder settings: per-frame interpolation by
  looking rows up in the table, each vehicle and each lane dash drawn by its own OpenCV call,
  the road redrawn every frame, and PyAV/swscale's ``bgr24 -> yuv420p`` conversion;
* ``render_clips`` with ``--workers`` processes (default: every core), aggregate.

Each figure is given per wall-clock second and per CPU-second (process time, workers
included): on a shared machine the wall figure falls with the load, the CPU figure is what one
core delivers. The load average is printed alongside.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.readers import read_tracks  # noqa: E402
from analysis.tracks import Tracks  # noqa: E402
from renderer.clips import (  # noqa: E402
    ClipsSettings,
    RenderSettings,
    clip_frames,
    plan_clips,
    render_clips,
)
from renderer.draw import Style  # noqa: E402
from renderer.encode import EncoderSettings, H264Writer  # noqa: E402
from renderer.poses import row_poses  # noqa: E402
from renderer.road import RoadSection  # noqa: E402

SAMPLE = REPO / "analysis" / "data" / "sample_traffic.txt.gz"


def reference_clip(
    tracks: Tracks,
    poses: pd.DataFrame,
    road: RoadSection,
    *,
    target: int,
    start_frame: int,
    settings: RenderSettings,
    path: Path,
) -> int:
    """The plain way: look every vehicle up per frame, draw one call per shape, swscale."""
    s, st = settings, Style()
    ppm = s.px_per_m
    u0, v0 = (s.width - 1) / 2, (s.height - 1) / 2
    by_frame = {f: g for f, g in poses.groupby("frame")}
    out = av.open(str(path), "w", format="mp4", options={"movflags": "+faststart"})
    stream = out.add_stream("libx264", rate=s.fps)
    stream.width, stream.height, stream.pix_fmt = s.width, s.height, "yuv420p"
    enc = EncoderSettings()
    stream.options = {
        "crf": str(enc.crf),
        "preset": enc.preset,
        **({"tune": enc.tune} if enc.tune else {}),
    }
    stream.codec_context.thread_count = 1
    for k in range(s.n_out):
        f = start_frame + k * tracks.fps / s.fps
        f0, f1 = int(np.floor(f + 1e-9)), int(np.floor(f + 1e-9)) + 1
        a = f - f0
        # The target is recorded at both (candidate windows guarantee it).
        g0, g1 = by_frame[f0], by_frame[f1]
        img = np.zeros((s.height, s.width, 3), np.uint8)
        img[:] = st.background
        t0 = g0[g0["vehicle_id"] == target].iloc[0]
        t1 = g1[g1["vehicle_id"] == target].iloc[0] if a > 0 else t0
        vx = t0["cx"] * (1 - a) + t1["cx"] * a
        vy = t0["cy"] * (1 - a) + t1["cy"] * a
        top = int(round(v0 + (0 - vy) * ppm))
        bottom = int(round(v0 + (road.width - vy) * ppm))
        cv2.rectangle(img, (0, top), (s.width, bottom), st.road, -1)
        for y in road.edges:
            r = int(round(v0 + (y - vy) * ppm))
            cv2.line(img, (0, r), (s.width, r), st.marking, 2)
        x_left = vx - u0 / ppm
        first = np.floor(x_left / st.dash_period_m) * st.dash_period_m
        for y in road.lane_lines:
            r = int(round(v0 + (y - vy) * ppm))
            xd = first
            while xd < x_left + s.width / ppm:
                ua = int(round(u0 + (xd - vx) * ppm))
                ub = int(round(u0 + (xd + st.dash_m - vx) * ppm))
                cv2.line(img, (ua, r), (ub, r), st.marking, 2)
                xd += st.dash_period_m
        for _, r0 in g0.iterrows():
            vid = r0["vehicle_id"]
            if a > 0:
                m = g1[g1["vehicle_id"] == vid]
                if len(m) == 0:
                    continue
                r1 = m.iloc[0]
            else:
                r1 = r0
            cx = r0["cx"] * (1 - a) + r1["cx"] * a
            cy = r0["cy"] * (1 - a) + r1["cy"] * a
            h = r0["heading"] * (1 - a) + r1["heading"] * a
            if not (road.x_start <= cx <= road.x_end):
                continue
            rect = (
                (u0 + (cx - vx) * ppm, v0 + (cy - vy) * ppm),
                (r0["length"] * ppm, r0["width"] * ppm),
                np.degrees(h),
            )
            box = cv2.boxPoints(rect).astype(np.int32)
            color = st.target if vid == target else st.vehicle
            cv2.fillPoly(img, [box], color, lineType=cv2.LINE_AA)
        frame = av.VideoFrame.from_ndarray(img, format="bgr24").reformat(format="yuv420p")
        frame.pts = k
        out.mux(stream.encode(frame))
    out.mux(stream.encode(None))
    out.close()
    return s.n_out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--size", default="960x540")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    (tracks,) = read_tracks(SAMPLE)
    settings = RenderSettings(seconds=args.seconds, width=w, height=h)
    plan = plan_clips([tracks], n=args.clips, select="all", settings=settings)
    road = plan.roads[0]
    poses = row_poses(tracks, road)
    arrays = {c: poses[c].to_numpy() for c in poses.columns}
    jobs = plan.jobs[: args.clips]
    n_frames = settings.n_out * len(jobs)
    print(
        f"sample traffic: {len(jobs)} clips x {settings.n_out} frames at {w}x{h}, "
        f"{settings.fps} fps; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )

    def frames_of(job):  # noqa: ANN001, ANN202 - local helper
        return clip_frames(
            arrays,
            road,
            target=job.vehicle_id,
            start_frame=job.start_frame,
            fps_in=tracks.fps,
            settings=settings,
        )

    def timed(fn, frames: int) -> tuple[float, float]:  # noqa: ANN001 - local helper
        """(wall, CPU) frames per second of ``fn()``; CPU time includes finished children."""
        c0 = time.process_time() + _children_cpu()
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
        cpu = time.process_time() + _children_cpu() - c0
        return frames / wall, frames / cpu

    results: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory(prefix="tdbm-bench-render-") as tmp:
        tmpdir = Path(tmp)

        def product() -> None:
            for job in jobs:
                with H264Writer(
                    tmpdir / f"{job.clip_id}.mp4",
                    width=w,
                    height=h,
                    fps=settings.fps,
                    settings=EncoderSettings(threads=1),
                ) as wr:
                    for image in frames_of(job):
                        wr.write(image)

        def draw_only() -> None:
            for job in jobs:
                for _ in frames_of(job):
                    pass

        sample = [im.copy() for i, im in enumerate(frames_of(jobs[0])) if i % 30 == 0]

        def convert_only() -> None:
            for i in range(n_frames):
                cv2.cvtColor(sample[i % len(sample)], cv2.COLOR_BGR2YUV_I420)

        # x264 alone on real frames: the first 150 frames of each clip, converted beforehand
        # (kept small: 150 I420 frames at 960x540 are ~120 MB).
        n_enc = min(150, settings.n_out)
        planes = []
        for job in jobs:
            it = frames_of(job)
            planes.append([cv2.cvtColor(next(it), cv2.COLOR_BGR2YUV_I420) for _ in range(n_enc)])

        def encode_only() -> None:
            for j, frames in enumerate(planes):
                out = av.open(str(tmpdir / f"x264-{j}.mp4"), "w", format="mp4")
                stream = out.add_stream("libx264", rate=settings.fps)
                stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                enc = EncoderSettings()
                stream.options = {"crf": str(enc.crf), "preset": enc.preset}
                if enc.tune:
                    stream.options = {**stream.options, "tune": enc.tune}
                stream.codec_context.thread_count = 1
                for k, plane in enumerate(frames):
                    f = av.VideoFrame.from_ndarray(plane, format="yuv420p")
                    f.pts = k
                    out.mux(stream.encode(f))
                out.mux(stream.encode(None))
                out.close()

        def reference() -> None:
            for job in jobs:
                reference_clip(
                    tracks,
                    poses,
                    road,
                    target=job.vehicle_id,
                    start_frame=job.start_frame,
                    settings=settings,
                    path=tmpdir / f"ref-{job.clip_id}.mp4",
                )

        n_par = max(len(jobs), 2 * args.workers)

        def parallel() -> None:
            render_clips(
                [tracks],
                tmpdir / "parallel",
                ClipsSettings.of(
                    n=n_par, seconds=args.seconds, size=(w, h), select="all", workers=args.workers
                ),
            )

        results["product, one process (draw + convert + x264)"] = timed(product, n_frames)
        results["  draw only"] = timed(draw_only, n_frames)
        results["  BGR->I420 (cv2) only"] = timed(convert_only, n_frames)
        results["  x264 (same settings, threads=1) only"] = timed(encode_only, n_enc * len(jobs))
        planes.clear()  # free the pre-converted frames before the next runs
        results["reference loop, one process"] = timed(reference, n_frames)
        results[f"render_clips, {args.workers} workers, {n_par} clips, incl. planning"] = timed(
            parallel, n_par * settings.n_out
        )

    print(f"{'':<58} {'wall':>8} {'per CPU-s':>10}   (frames/s)")
    for name, (wall, cpu) in results.items():
        print(f"{name:<58} {wall:8.0f} {cpu:10.0f}")
    e2e = results["product, one process (draw + convert + x264)"][1]
    ref = results["reference loop, one process"][1]
    print(f"product / reference (per CPU-second): {e2e / ref:.1f}x")
    print(f"load average after: {os.getloadavg()[0]:.1f}")


def _children_cpu() -> float:
    """CPU seconds of finished child processes (render_clips' workers)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


if __name__ == "__main__":
    main()
