"""Benchmark: the RISEE road frame from its OpenDRIVE map, pyxodr-omega-prime against SUMO.

    .venv/bin/python bench/risee_map.py [--data ../shared/data/risee] [--every 5]

Every vehicle centre of every RISEE scenario (every ``--every``-th frame) is placed in a lane
and given its distance from that lane's centre line by three geometries of the same map:

* ``exact``: :class:`analysis.readers.opendrive.LaneFrame`, the map's own polynomials sampled
  at 0.1 m by pyxodr-omega-prime (what the reader uses);
* ``sumo``: ``netconvert --opendrive-files`` (SUMO's import: one width per lane and edge),
  points projected onto the lane shapes with ``sumolib.geomhelper``;
* ``sumo-lane-shapes``: the same with ``--opendrive.lane-shapes`` (shapes that follow the
  map's lane borders).

It prints, against ``exact``, the share of points put in the same lane and the difference of
the distance from the lane centre; the shares of points inside their lane by each; the lane
widths each geometry has at the ramp and the acceleration lane; and the points per second of
each projection. Needs the ``sim`` extra (SUMO). Figures go in docs/trajectory_core.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.readers.opendrive import load_lane_frame  # noqa: E402
from analysis.readers.risee import _present, _read_table  # noqa: E402


def centres(data: Path, every: int) -> np.ndarray:
    """Every recorded vehicle centre [m, map frame] of every scenario, every ``every`` frames."""
    pts = []
    for path in sorted((data / "trajectories").glob("scenario_*.csv")):
        table, _, groups = _read_table(path)
        for g in groups:
            rows = np.arange(len(table)) if g == "Ego" else np.flatnonzero(_present(table, g, ""))
            rows = rows[::every]
            pts.append(table[[f"{g}_PosX(M)", f"{g}_PosY(M)"]].to_numpy()[rows])
    return np.concatenate(pts)


def sumo_lanes(
    xodr: Path, workdir: Path, *, lane_shapes: bool
) -> list[tuple[int, np.ndarray, float]]:
    """(canonical lane, centre polyline, width) of the direction-of-travel driving lanes."""
    import sumolib

    net_file = workdir / f"net{'-ls' if lane_shapes else ''}.xml"
    cmd = [
        sumolib.checkBinary("netconvert"),
        "--opendrive-files", str(xodr),
        "--offset.disable-normalization", "true",
        "-o", str(net_file),
    ]  # fmt: skip
    if lane_shapes:
        cmd += ["--opendrive.lane-shapes", "true"]
    subprocess.run(cmd, check=True, capture_output=True)
    net = sumolib.net.readNet(str(net_file), withInternal=False)
    out = []
    for edge in net.getEdges():
        if not edge.getID().startswith("-") or edge.getID().startswith("-23"):
            continue  # the other direction and the unconnected road 23
        driving = [ln for ln in edge.getLanes() if ln.allows("passenger") and ln.getWidth() > 0.5]
        # SUMO numbers lanes from the right; canonical 1 is the leftmost driving lane.
        for rank, lane in enumerate(reversed(driving), start=1):
            out.append((rank, np.array(lane.getShape()), lane.getWidth()))
    return out


def sumo_place(points: np.ndarray, lanes: list[tuple[int, np.ndarray, float]]):
    """Nearest lane centre per point with sumolib, and the distance to it [m]."""
    from sumolib import geomhelper

    lane = np.zeros(len(points), dtype=int)
    dist = np.full(len(points), np.inf)
    inside = np.zeros(len(points), dtype=bool)
    for i, (x, y) in enumerate(points):  # sumolib projects one point at a time
        for rank, shape, width in lanes:
            if not shape[0, 0] - 5 <= x <= shape[-1, 0] + 5:
                continue
            _, d = geomhelper.polygonOffsetAndDistanceToPoint((x, y), shape.tolist(), False)
            if d < dist[i]:
                lane[i], dist[i], inside[i] = rank, d, d <= width / 2
    return lane, dist, inside


def exact_place(points: np.ndarray, frame):
    s, lane, _, inside = frame.road_coordinates(points[:, 0], points[:, 1])
    _, t = frame.project(points[:, 0], points[:, 1])
    inner, outer = frame.boundaries(s)
    k = lane - 1
    cols = np.arange(len(points))
    centre = (inner[k, cols] + outer[k, cols]) / 2
    return lane, np.abs(t - centre), inside


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "risee")
    ap.add_argument("--every", type=int, default=5)
    args = ap.parse_args()
    xodr = args.data / "map.xodr"

    t0 = time.perf_counter()
    frame = load_lane_frame(xodr)
    print(f"exact frame (pyxodr-omega-prime, import + build): {time.perf_counter() - t0:.2f} s")
    pts = centres(args.data, args.every)
    print(f"{len(pts):,} vehicle centres (every {args.every}th frame of 179 scenarios)")
    t0 = time.perf_counter()
    lane_x, dist_x, inside_x = exact_place(pts, frame)
    rate_x = len(pts) / (time.perf_counter() - t0)
    print(f"exact: {rate_x:,.0f} points/s (vectorised); inside their lane {inside_x.mean():.2%}")

    s_probe = np.array([20.0, 60.0, 95.0, 150.0, 250.0, 300.0])
    inner, outer = frame.boundaries(s_probe)
    print("exact lane 3 widths at s =", s_probe.tolist(), "m:", np.round(inner[2] - outer[2], 2))

    with tempfile.TemporaryDirectory() as tmp:
        sub = pts[:: max(1, len(pts) // 20000)]  # sumolib is a per-point Python loop
        lx, dx, _ = exact_place(sub, frame)
        for shapes in (False, True):
            name = "sumo-lane-shapes" if shapes else "sumo"
            lanes = sumo_lanes(xodr, Path(tmp), lane_shapes=shapes)
            t0 = time.perf_counter()
            ls, ds, ins = sumo_place(sub, lanes)
            rate = len(sub) / (time.perf_counter() - t0)
            diff = np.abs(ds - dx)
            same = ls == lx
            widths = sorted({round(w, 2) for r, _, w in lanes if r == 3})
            print(
                f"{name}: {len(sub):,} points, {rate:,.0f} points/s; same lane as exact "
                f"{same.mean():.2%}; |distance from lane centre| differs by median "
                f"{np.median(diff[same]):.2f} m, p95 {np.percentile(diff[same], 95):.2f} m, "
                f"max {diff[same].max():.2f} m; inside their lane {ins.mean():.2%}; lane 3 "
                f"widths {widths} m"
            )
            by_lane = pd.Series(same).groupby(lx).mean()
            print(f"  same lane by exact lane: {by_lane.round(4).to_dict()}")


if __name__ == "__main__":
    main()
