"""Benchmark: `tdbm features` end to end (read + features + write) against a plain reference.

    .venv/bin/python bench/features.py [--rows 1000000] [--per-frame 150] [--slice-frames 60]

It writes a synthetic NGSIM ``.txt`` of about ``--rows`` rows with about ``--per-frame``
vehicles present per frame (five lanes, in-lane weaving, lane changes, 10 Hz), and times

- the pipeline in this process (read, features, parquet), as a library caller runs it;
- ``tdbm features FILE --out F.parquet`` as a user runs it: a fresh process, from its start to
  the output written (imports included), on the single-spaced file and on the same rows in the
  official NGSIM layout (fields padded with runs of spaces);

then the loop reference (``bench/reference_features.py``) on a slice of ``--slice-frames``
frames, and prints the largest relative difference between the two on that slice. ``--parts``
also prints the CPU seconds of each part of the pipeline, one thread each (the functions it
times exist on older commits too, so it can time them: ``PYTHONPATH=<checkout> python
bench/features.py --parts``). The load
average is printed before and after: other jobs on the machine slow every figure. Figures go in
a dated docs/results file, linked from docs/benchmarks.md.

``--interaction`` times only the 2-D interaction measures of the extended set (2-D TTC, ACT,
DRAC; :mod:`analysis.interaction`) on the whole synthetic traffic, then the paper and the
extended set's whole feature computation, then the measures against a plain loop over the pairs
of each frame (scalar arithmetic, no numpy) on a slice, and prints the largest difference
between the two on that slice.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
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
from analysis.road import DEFAULT_LANE_WIDTH, front_to_centre  # noqa: E402
from analysis.tracks import Tracks, from_frame  # noqa: E402
from app.services.feature_tables import features_table  # noqa: E402
from app.services.feature_tables import write_table as _write  # noqa: E402

LANES, LANE_WIDTH, ROAD_M, FPS = 5, DEFAULT_LANE_WIDTH, 1200.0, 10.0
# The `tdbm` entry point, for when the console script is not beside this interpreter.
ENTRY = "import sys; from app.cli import main; sys.argv[0] = 'tdbm'; sys.exit(main())"
# What `tdbm features SRC --out OUT` does, phase by phase, in a fresh process: prints the CPU
# (user + system) and wall seconds of each phase as JSON.
PHASES = """
import json, resource, sys, time, warnings
def now():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime, time.perf_counter()
marks = [now()]
import app.cli  # every command module, as `tdbm` starts
from analysis.features import compute_features
from analysis.readers import read_tracks
from app.services.feature_tables import write_table as _write
marks.append(now())
warnings.simplefilter("ignore")
(tracks,) = read_tracks(sys.argv[1])
marks.append(now())
table = compute_features(tracks)
marks.append(now())
_write(table, __import__("pathlib").Path(sys.argv[2]))
marks.append(now())
names = ("imports", "read", "features", "write")
print(json.dumps({n: [b[0] - a[0], b[1] - a[1]] for n, a, b in zip(names, marks, marks[1:])}))
"""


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


def relative_differences(a: pd.DataFrame, b: pd.DataFrame) -> dict[str, float]:
    """Largest |a - b| / max(|a|, |b|) of every feature and count; inf where NaNs differ."""
    worst = {}
    for key in (*FEATURE_KEYS, "lane_changes", *COUNT_COLUMNS):
        x, y = a[key].to_numpy(float), b[key].to_numpy(float)
        if not (np.isnan(x) == np.isnan(y)).all():
            worst[key] = float("inf")
            continue
        ok = ~np.isnan(x)
        scale = np.maximum(np.abs(x[ok]), np.abs(y[ok]))
        nz = scale > 0
        worst[key] = float(np.max(np.abs(x[ok] - y[ok])[nz] / scale[nz])) if nz.any() else 0.0
    return worst


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def cli_seconds(src: Path, out: Path) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of ``tdbm features SRC --out OUT`` in a fresh
    process, from its start to the output written."""
    script = Path(sys.executable).with_name("tdbm")
    command = [str(script)] if script.is_file() else [sys.executable, "-c", ENTRY]
    out.unlink(missing_ok=True)
    cpu0 = _child_cpu()
    t0 = time.perf_counter()
    done = subprocess.run(
        [*command, "features", str(src), "--out", str(out)], capture_output=True, text=True
    )
    seconds = time.perf_counter() - t0
    if done.returncode != 0 or not out.is_file():
        raise SystemExit(f"tdbm features failed ({done.returncode}): {done.stderr[-2000:]}")
    return seconds, _child_cpu() - cpu0


def padded_layout(src: Path, dst: Path) -> None:
    """The same rows with each field after a run of three spaces, as the official files pad."""
    dst.write_bytes(b"   " + src.read_bytes().replace(b" ", b"   ").replace(b"\n", b"\n   "))


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _rates(n_rows: int, seconds: list[float]) -> str:
    best, median = min(seconds), statistics.median(seconds)
    return (
        f"best {best:.2f} s = {n_rows / best:,.0f} rows/s, median {median:.2f} s = "
        f"{n_rows / median:,.0f} rows/s (range {min(seconds):.2f}–{max(seconds):.2f} s, "
        f"{len(seconds)} runs)"
    )


def cpu_by_part(src: Path) -> dict[str, float]:
    """CPU seconds (best of two) of each part of the pipeline on ``src``, one thread each."""
    from analysis import features as F
    from analysis.kinematics import _kinematics
    from analysis.readers import read_tracks

    def cpu(f, *a, **k):
        best, out = float("inf"), None
        for _ in range(2):
            c0 = time.process_time()
            out = f(*a, **k)
            best = min(best, time.process_time() - c0)
        return best, out

    parts: dict[str, float] = {}
    parts["read (parse, checks, canonical table)"], (tracks,) = cpu(read_tracks, src)
    d = tracks.data
    vid, frame, lane = (d[c].to_numpy() for c in ("vehicle_id", "frame", "lane"))
    x, y, length = (d[c].to_numpy() for c in ("x", "y", "length"))
    p = F.FeatureParams()
    parts["derivatives (Savitzky–Golay)"], kin = cpu(_kinematics, tracks, p.smooth_window_s)
    speed = F._speed(tracks, kin.vx, kin.vy)
    parts["v_nei pairwise terms"], _ = cpu(
        F._nei_rates,
        frame,
        front_to_centre(x, 0.0, length)[0],
        y,
        speed,
        r_nei=p.r_nei_m,
        d_min=p.d_min_m,
        workers=1,
    )
    t_index, index = cpu(F._LaneIndex.build, frame, lane, x, p.r_adj_m)
    t_lead, _ = cpu(F._leader_follower, index, x, length, speed)
    t_adj, _ = cpu(F._adjacent, index, speed, p.r_adj_m)
    parts["leader, follower, adjacent lanes"] = t_index + t_lead + t_adj
    t_change, change = cpu(F.lane_change_rows, vid, frame, lane, min_frames=int(p.k_s * FPS))
    t_center, _ = cpu(F._center_integrand, tracks, kin.vy, change, p)
    parts["lane changes, s_center"] = t_change + t_center
    q = F.frame_quantities(tracks, p)
    parts["aggregation"], _ = cpu(F.aggregate, tracks, q, F.default_windows(tracks, None))
    parts["compute_features (all threads)"], _ = cpu(F.compute_features, tracks)
    return parts


def cpu_by_phase(src: Path, out: Path) -> dict[str, list[float]]:
    """[CPU, wall] seconds of each phase of the features command in a fresh process."""
    import json

    done = subprocess.run(
        [sys.executable, "-c", PHASES, str(src), str(out)], capture_output=True, text=True
    )
    if done.returncode != 0:
        raise SystemExit(f"phase timing failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _loop_contact(px, py, ux, uy, rx, ry):
    """First overlap time of two rectangles at constant velocity, one pair, plain Python."""
    lo, hi = 0.0, float("inf")
    for p, u, r in ((px, ux, rx), (py, uy, ry)):
        if u == 0.0:
            if abs(p) >= r:
                return float("inf"), 0.0
            continue
        a, b = sorted(((-r - p) / u, (r - p) / u))
        lo, hi = max(lo, a), min(hi, b)
    return (lo, 0.0) if lo < hi else (float("inf"), 0.0)


def interaction_reference(frame, x, y, vx, vy, length, width, cap):
    """2-D TTC and ACT per row by a loop over the other cars of the frame (the reference)."""
    x, y, vx, vy = x.tolist(), y.tolist(), vx.tolist(), vy.tolist()  # plain floats
    length, width = length.tolist(), width.tolist()
    rows_of: dict[int, list[int]] = {}
    for i, f in enumerate(frame.tolist()):
        rows_of.setdefault(f, []).append(i)
    ttc = [float("nan")] * len(x)
    act = [float("nan")] * len(x)
    for rows in rows_of.values():
        for i in rows:
            best_t = best_a = float("inf")
            for j in rows:
                if j == i:
                    continue
                px, py = x[j] - x[i], y[j] - y[i]
                ux, uy = vx[j] - vx[i], vy[j] - vy[i]
                rx, ry = (length[i] + length[j]) / 2, (width[i] + width[j]) / 2
                best_t = min(best_t, _loop_contact(px, py, ux, uy, rx, ry)[0])
                gx, gy = max(abs(px) - rx, 0.0), max(abs(py) - ry, 0.0)
                d = (gx * gx + gy * gy) ** 0.5
                if d == 0.0:
                    best_a = 0.0
                    continue
                sx = (px > 0) - (px < 0)
                sy = (py > 0) - (py < 0)
                rate = (gx * sx * ux + gy * sy * uy) / d
                if rate < 0:
                    best_a = min(best_a, d / -rate)
            if len(rows) > 1:
                ttc[i], act[i] = min(best_t, cap), min(best_a, cap)
    return np.array(ttc), np.array(act)


def interaction_bench(tracks: Tracks, slice_frames: int, repeat: int) -> None:
    """Time the vectorised 2-D measures against the loop reference (module docstring)."""
    from analysis.features import TTC_CAP_S
    from analysis.interaction import interaction_measures

    d = tracks.data
    rng = np.random.default_rng(1)
    cols = {
        "frame": d["frame"].to_numpy(),
        "x": d["x"].to_numpy() - d["length"].to_numpy() / 2,
        "y": d["y"].to_numpy(),
        "vx": d["speed"].to_numpy(),
        "vy": rng.normal(0.0, 0.3, len(d)),
        "length": d["length"].to_numpy(),
        "width": d["width"].to_numpy(),
    }
    seconds = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fast = interaction_measures(**cols, cap=TTC_CAP_S)
        seconds.append(time.perf_counter() - t0)
    print(f"2-D measures, vectorised, whole traffic: {_rates(len(d), seconds)}")
    for feature_set in ("paper", "extended"):  # interleaved, so both see the same load
        runs = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            compute_features(tracks, feature_set=feature_set)
            runs.append(time.perf_counter() - t0)
        print(f"compute_features, {feature_set} set: {_rates(len(d), runs)}")
    frames = np.sort(np.unique(cols["frame"]))
    mid = frames[len(frames) // 2]
    part = (cols["frame"] >= mid) & (cols["frame"] < mid + slice_frames)
    sliced = {k: v[part] for k, v in cols.items()}
    t0 = time.perf_counter()
    ttc, act = interaction_reference(**sliced, cap=TTC_CAP_S)
    ref_time = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = interaction_measures(**sliced, cap=TTC_CAP_S)
    ours_time = time.perf_counter() - t0
    n = int(part.sum())
    print(
        f"on a slice of {n:,} rows: loop reference {ref_time:.2f} s ({n / ref_time:,.0f} rows/s), "
        f"vectorised {ours_time:.3f} s ({n / ours_time:,.0f} rows/s): "
        f"{ref_time / ours_time:,.0f}x"
    )
    err = max(
        float(np.nanmax(np.abs(ours["ttc2d"] - ttc))), float(np.nanmax(np.abs(ours["act"] - act)))
    )
    print(f"largest difference on the slice (2-D TTC, ACT): {err:.2e} s")
    del fast


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--per-frame", type=int, default=150)
    ap.add_argument("--slice-frames", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--parts", action="store_true", help="also time each part (CPU seconds)")
    ap.add_argument(
        "--interaction", action="store_true", help="time only the 2-D interaction measures"
    )
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    print(f"load average before: {_load()}")
    if args.interaction:
        tracks = synthetic_traffic(args.rows, args.per_frame)
        per_frame = tracks.data.groupby("frame").size()
        print(f"input: {len(tracks):,} rows, {per_frame.median():.0f} per frame (median)")
        interaction_bench(tracks, args.slice_frames, args.repeat)
        print(f"load average after: {_load()}")
        return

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

        seconds = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            table = features_table([src])
            _write(table, tmp_path / "features.parquet")
            seconds.append(time.perf_counter() - t0)
        fast_rate = len(tracks) / min(seconds)
        print(f"in this process (read + features + parquet): {_rates(len(tracks), seconds)}")

        out = tmp_path / "cli.parquet"
        runs = [cli_seconds(src, out) for _ in range(args.repeat)]
        print(
            "as a user runs it (`tdbm features FILE --out F.parquet`, process start to output "
            f"written): {_rates(len(tracks), [r[0] for r in runs])}; CPU (user + system) "
            f"median {statistics.median(r[1] for r in runs):.2f} s"
        )
        cli_table = pd.read_parquet(out)
        pd.testing.assert_frame_equal(cli_table, table)  # the same table either way
        padded = tmp_path / "official_layout.txt"
        padded_layout(src, padded)
        runs = [cli_seconds(padded, out) for _ in range(args.repeat)]
        print(
            "  the same rows in the official padded layout: "
            f"{_rates(len(tracks), [r[0] for r in runs])}; CPU median "
            f"{statistics.median(r[1] for r in runs):.2f} s"
        )
        if args.parts:
            print("phases of one fresh process (imports as `tdbm` starts), CPU and wall seconds:")
            for name, (cpu, wall) in cpu_by_phase(src, tmp_path / "phases.parquet").items():
                print(f"  {name:<40}{cpu:6.3f}{wall:8.3f}")
            print("CPU seconds by part, one thread each (best of two):")
            for name, seconds in cpu_by_part(src).items():
                print(f"  {name:<40}{seconds:6.3f}")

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
        print(f"speed-up (in this process): {fast_rate / ref_rate:,.0f}x")
        diffs = relative_differences(ours, ref)
        key = max(diffs, key=diffs.__getitem__)
        others = max(v for k, v in diffs.items() if k != key)
        print(
            f"largest relative difference: {diffs[key]:.2e} ({key}); every other feature and "
            f"count within {others:.2e}"
        )
    print(f"load average after: {_load()}")


if __name__ == "__main__":
    main()
