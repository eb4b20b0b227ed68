"""A plain reference implementation of the ten features, written for clarity, not speed.

It follows DESIGN §4 line by line with per-vehicle and per-frame loops and shares no code with
:mod:`analysis.features` (only scipy's Savitzky–Golay filter and the parameter record), so the
benchmark and the golden-file test can compare two independent readings of the definitions.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

from analysis.features import FeatureParams
from analysis.tracks import Tracks

__all__ = ["reference_features"]


def _window_length(window_s: float, fps: float, n: int) -> int | None:
    w = int(round(window_s * fps))
    if w % 2 == 0:
        w += 1 if window_s * fps >= w else -1
    w = max(w, 5)
    if n < w:
        w = n if n % 2 else n - 1
    return w if w >= 5 else None


def _mean_of(values: dict[int, float], idx: list[int]) -> tuple[float, int]:
    """Mean of the values a vehicle's rows have, and how many rows had one."""
    got = [values[i] for i in idx if i in values and not math.isnan(values[i])]
    return (sum(got) / len(got) if got else math.nan), len(got)


def reference_features(tracks: Tracks, params: FeatureParams | None = None) -> pd.DataFrame:
    """Features of each whole track, by loops (see module docstring)."""
    p = params or FeatureParams()
    fps, dt = tracks.fps, 1.0 / tracks.fps
    rows = tracks.data.to_dict("records")
    by_vehicle: dict[int, list[int]] = defaultdict(list)
    by_frame: dict[int, list[int]] = defaultdict(list)
    for i, r in enumerate(rows):
        by_vehicle[r["vehicle_id"]].append(i)
        by_frame[r["frame"]].append(i)

    # Smoothed derivatives, one vehicle at a time.
    vx, vy, jx, jy = (np.full(len(rows), np.nan) for _ in range(4))
    for idx in by_vehicle.values():
        w = _window_length(p.smooth_window_s, fps, len(idx))
        if w is None:
            continue
        # Positions relative to the track's first sample keep the filter's digits.
        xs = np.array([rows[i]["x"] - rows[idx[0]]["x"] for i in idx])
        ys = np.array([rows[i]["y"] - rows[idx[0]]["y"] for i in idx])
        for out, values, k in ((vx, xs, 1), (vy, ys, 1), (jx, xs, 3), (jy, ys, 3)):
            out[idx] = savgol_filter(values, w, 3, deriv=k, delta=dt, mode="interp")
    speed = []
    for i, r in enumerate(rows):
        s = math.hypot(vx[i], vy[i])
        speed.append(r["speed"] if math.isnan(s) else s)

    def y_for_distance(r: dict) -> float:
        if tracks.has_lateral:
            return r["y"]
        return (r["lane"] - 0.5) * p.lane_width

    # Neighbours, one frame at a time.
    rel_front, gap_front, rel_back, rel_left, rel_right = ({} for _ in range(5))
    nei_rate, has_nei = {}, {}
    for idx in by_frame.values():
        for i in idx:
            me = rows[i]
            ahead, behind = None, None
            left, right = [], []
            rate, any_nei = 0.0, False
            for j in idx:
                if j == i:
                    continue
                other = rows[j]
                dx = other["x"] - me["x"]
                if other["lane"] == me["lane"]:
                    if dx > 0 and (ahead is None or other["x"] < rows[ahead]["x"]):
                        ahead = j
                    if dx < 0 and (behind is None or other["x"] > rows[behind]["x"]):
                        behind = j
                if abs(dx) <= p.r_adj_m:
                    if other["lane"] == me["lane"] - 1:
                        left.append(speed[i] - speed[j])
                    if other["lane"] == me["lane"] + 1:
                        right.append(speed[i] - speed[j])
                centre_dx = (other["x"] - other["length"] / 2) - (me["x"] - me["length"] / 2)
                dist = math.hypot(centre_dx, y_for_distance(other) - y_for_distance(me))
                if dist <= p.r_nei_m:
                    any_nei = True
                    rate += max(0.0, (speed[i] - speed[j]) / max(dist, p.d_min_m))
            if ahead is not None:
                rel_front[i] = speed[i] - speed[ahead]
                gap_front[i] = rows[ahead]["x"] - rows[ahead]["length"] - me["x"]
            if behind is not None:
                rel_back[i] = speed[i] - speed[behind]
            if left:
                rel_left[i] = sum(left) / len(left)
            if right:
                rel_right[i] = sum(right) / len(right)
            nei_rate[i] = rate
            has_nei[i] = any_nei

    # Lane centres: median y of each lane, or the configured geometry.
    if p.lane_centres_m is not None:
        centre = dict(p.lane_centres_m)
    else:
        per_lane: dict[int, list[float]] = defaultdict(list)
        for r in rows:
            per_lane[r["lane"]].append(r["y"])
        centre = {lane: float(np.median(v)) for lane, v in per_lane.items()}

    min_frames = math.ceil(p.k_s * fps - 1e-9)
    k_frames = math.floor(p.k_s * fps + 1e-9)
    m = max(1, round(p.tau_s * fps))
    out = []
    for vid, idx in by_vehicle.items():
        # Runs of one lane id; stable ones last k seconds or touch the ends of the track.
        runs: list[list[int]] = []
        for i in idx:
            if runs and rows[runs[-1][-1]]["lane"] == rows[i]["lane"]:
                runs[-1].append(i)
            else:
                runs.append([i])
        stable = [
            run
            for n, run in enumerate(runs)
            if rows[run[-1]]["frame"] - rows[run[0]]["frame"] + 1 >= min_frames
            or n == 0
            or n == len(runs) - 1
        ]
        change_frames = [
            rows[b[0]]["frame"]
            for a, b in zip(stable, stable[1:], strict=False)
            if rows[a[0]]["lane"] != rows[b[0]]["lane"]
        ]
        center = 0.0
        for pos, i in enumerate(idx):
            f = rows[i]["frame"]
            masked = any(abs(f - c) <= k_frames for c in change_frames)
            s_c = 0.0 if masked else rows[i]["y"] - centre[rows[i]["lane"]]
            moved = 0.0
            for q in idx[max(0, pos - m + 1) : pos + 1]:
                if rows[q]["frame"] > f - m:
                    moved += abs(vy[q]) * dt
            center += abs(s_c) * (p.mu_m + moved) * dt

        v_front, n_front = _mean_of(rel_front, idx)
        v_back, n_back = _mean_of(rel_back, idx)
        v_left, n_left = _mean_of(rel_left, idx)
        v_right, n_right = _mean_of(rel_right, idx)
        s_front, _ = _mean_of(gap_front, idx)
        n = len(idx)
        out.append(
            {
                "vehicle_id": vid,
                "start_frame": rows[idx[0]]["frame"],
                "end_frame": rows[idx[-1]]["frame"],
                "n_frames": n,
                "v_front": v_front,
                "v_back": v_back,
                "v_left": v_left,
                "v_right": v_right,
                "v_nei": sum(nei_rate[i] for i in idx) * dt,
                "v_avg": sum(speed[i] for i in idx) / n,
                "s_front": s_front,
                "j_l": (sum(abs(jy[i]) for i in idx) / n) if tracks.has_lateral else math.nan,
                "j_p": sum(abs(jx[i]) for i in idx) / n,
                "s_center": center if tracks.has_lateral else math.nan,
                "lane_changes": len(change_frames),
                "n_front": n_front,
                "n_back": n_back,
                "n_left": n_left,
                "n_right": n_right,
                "n_nei": sum(has_nei[i] for i in idx),
            }
        )
    return pd.DataFrame(out).sort_values("vehicle_id").reset_index(drop=True)
