"""Benchmark: `tdbm features` end to end (read + features + write) against a plain reference.

    .venv/bin/python bench/features.py [--rows 1000000] [--per-frame 150] [--slice-frames 60]

It writes a synthetic NGSIM ``.txt`` of about ``--rows`` rows with about ``--per-frame``
vehicles present per frame (five lanes, in-lane weaving, lane changes, 10 Hz), times the
vectorised pipeline on it, times the loop reference (``bench/reference_features.py``) on a slice
of ``--slice-frames`` frames, and prints the largest relative difference between the two on
that slice. Figures go in the README.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reference_features import reference_features  # noqa: E402

from analysis.features import COUNT_COLUMNS, compute_features  # noqa: E402
from analysis.keys import FEATURE_KEYS  # noqa: E402
from analysis.readers.ngsim import write_ngsim_txt  # noqa: E402
from analysis.tracks import Tracks, from_frame  # noqa: E402
from app.commands.features import _write, features_table  # noqa: E402

LANES, LANE_WIDTH, ROAD_M, FPS = 5, 3.7, 1200.0, 10.0


def synthetic_traffic(n_rows: int, per_frame: int, seed: int = 0) -> Tracks:
    """Free-flowing traffic on a straight five-lane road, ~``per_frame`` cars in view."""
    rng = np.random.default_rng(seed)
    mean_dwell = ROAD_M / 25.0 * FPS  # frames a car spends on the road
    rate = per_frame / mean_dwell  # arrivals per frame
    n_frames = int(n_rows / per_frame + mean_dwell)
    n_cars = rng.poisson(rate * n_frames)
    parts = []
    for vid in range(1, n_cars + 1):
        v = rng.uniform(18.0, 32.0)
        enter = rng.integers(0, n_frames)
        steps = int(ROAD_M / v * FPS)
        frame = enter + np.arange(steps)
        t = np.arange(steps) / FPS
        # A random start offset: no two cars share an exact position (a leader is strictly ahead).
        x = rng.uniform(0.0, 1.0) + v * t + rng.uniform(0.5, 2.0) * np.sin(rng.uniform(0.2, 1) * t)
        lane0 = rng.integers(1, LANES + 1)
        y = (lane0 - 0.5) * LANE_WIDTH + rng.uniform(0, 0.5) * np.sin(rng.uniform(0.5, 2) * t)
        if rng.random() < 0.2:  # one smooth lane change over 4 s
            side = 1 if lane0 == 1 else (-1 if lane0 == LANES else rng.choice([-1, 1]))
            tc = rng.uniform(0.2, 0.8) * t[-1]
            s = np.clip((t - tc) / 4.0 + 0.5, 0, 1)
            y = y + side * LANE_WIDTH * (1 - np.cos(np.pi * s)) / 2
        y += rng.normal(0, 0.02, steps)  # measurement noise
        keep = frame < n_frames
        parts.append(
            pd.DataFrame(
                {
                    "vehicle_id": vid,
                    "frame": frame[keep],
                    "x": x[keep],
                    "y": y[keep],
                    "speed": v,
                    "accel": 0.0,
                    "lane": np.clip(np.floor(y[keep] / LANE_WIDTH).astype(int) + 1, 1, LANES),
                    "length": 4.5,
                    "width": 1.8,
                    "preceding": 0,
                    "following": 0,
                }
            )
        )
    data = pd.concat(parts, ignore_index=True)
    return from_frame(data, fps=FPS, source="synthetic")


def _relative_difference(a: pd.DataFrame, b: pd.DataFrame) -> float:
    """Largest |a - b| / max(|a|, |b|) over every feature and count; NaNs must match."""
    worst = 0.0
    for key in (*FEATURE_KEYS, "lane_changes", *COUNT_COLUMNS):
        x, y = a[key].to_numpy(float), b[key].to_numpy(float)
        if not (np.isnan(x) == np.isnan(y)).all():
            return float("inf")
        ok = ~np.isnan(x)
        scale = np.maximum(np.abs(x[ok]), np.abs(y[ok]))
        nz = scale > 0
        if nz.any():
            worst = max(worst, float(np.max(np.abs(x[ok] - y[ok])[nz] / scale[nz])))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--per-frame", type=int, default=150)
    ap.add_argument("--slice-frames", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter("ignore")

    with tempfile.TemporaryDirectory(prefix="tdbm-bench-") as tmp:
        tmp_path = Path(tmp)
        tracks = synthetic_traffic(args.rows, args.per_frame)
        src = tmp_path / "synthetic.txt"
        write_ngsim_txt(tracks, src)
        per_frame = tracks.data.groupby("frame").size()
        print(
            f"input: {len(tracks):,} rows, {tracks.n_vehicles:,} vehicles, "
            f"{per_frame.median():.0f} per frame (median), {src.stat().st_size / 1e6:.0f} MB"
        )

        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            table = features_table([src])
            _write(table, tmp_path / "features.parquet")
            best = min(best, time.perf_counter() - t0)
        fast_rate = len(tracks) / best
        print(
            f"tdbm features end to end (read + features + parquet): {best:.2f} s, "
            f"{fast_rate:,.0f} rows/s (best of {args.repeat})"
        )

        # Both implementations on the same slice of frames.
        frames = np.sort(tracks.data["frame"].unique())
        mid = frames[len(frames) // 2]
        d = tracks.data
        part = d[(d["frame"] >= mid) & (d["frame"] < mid + args.slice_frames)]
        sliced = from_frame(part, fps=FPS, source="slice")
        t0 = time.perf_counter()
        ref = reference_features(sliced)
        ref_time = time.perf_counter() - t0
        ours = compute_features(sliced).sort_values("vehicle_id").reset_index(drop=True)
        ref_rate = len(sliced) / ref_time
        print(
            f"reference (loops) on {len(sliced):,} rows: {ref_time:.2f} s, {ref_rate:,.0f} rows/s"
        )
        print(f"speed-up: {fast_rate / ref_rate:,.0f}x")
        print(f"largest relative difference: {_relative_difference(ours, ref):.2e}")


if __name__ == "__main__":
    main()
