"""Which RISEE scenarios share a physical vehicle, so cross-validation can keep them together.

The data give no vehicle ids across scenarios, but every scenario replays a window of one drone
recording, so one physical vehicle follows one trajectory wherever it appears, as the ego in
one scenario or as an actor in another, only with each scenario's own clock. Two tracks of
different scenarios are taken as the same vehicle when, sampled every :data:`GRID_M` along
the road (centre ``s``) over the stretch both cover:

* they cover at least :data:`MIN_OVERLAP_M` together;
* the times at which they pass each point differ by one constant, up to a standard deviation
  of :data:`MAX_OFFSET_SD_S` (the two clocks' offset);
* their lateral positions agree to an RMS of :data:`MAX_LATERAL_RMS_M`;
* and the match says something: either the stretch is at least :data:`LONG_OVERLAP_M` long,
  or the vehicle's speed varies along it, so that its passing times depart from a constant
  speed by at least :data:`INFORMATIVE_RATIO` times the offset's deviation (two different
  cars cruising side by side at one speed would otherwise match).

On the 179 scenarios, replays of one track agree to millimetres and milliseconds, while the
closest pairs of different vehicles differ by tenths of a second or of a metre
(docs/validation.md gives the distributions). Scenarios linked by a shared vehicle, directly or
through others, form one group (connected components).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.tracks import Tracks

__all__ = [
    "GRID_M",
    "TrackSignatures",
    "same_vehicle_pairs",
    "scenario_groups",
    "track_signatures",
]

GRID_M = 2.0
MIN_OVERLAP_M = 30.0
LONG_OVERLAP_M = 100.0
MAX_OFFSET_SD_S = 0.01
MAX_LATERAL_RMS_M = 0.5
INFORMATIVE_RATIO = 20.0


@dataclass(frozen=True)
class TrackSignatures:
    """Every track's passing time and lateral position on a common grid along the road.

    Attributes
    ----------
    grid : ndarray of shape (g,)
        Centre positions along the road [m].
    time : ndarray of shape (n_tracks, g)
        Time the track's centre passes each grid point [s, its scenario's clock], NaN off it.
    lateral : ndarray of shape (n_tracks, g)
        Its lateral position there [m], NaN off it.
    owners : DataFrame
        ``scenario, vehicle_id`` of each track, in row order.
    """

    grid: np.ndarray
    time: np.ndarray
    lateral: np.ndarray
    owners: pd.DataFrame


def track_signatures(scenarios: dict[int, Tracks]) -> TrackSignatures:
    """Signatures of every track that moves forward (each scenario's road frame is the map's)."""
    lo = min(float((t.data["x"] - t.data["length"] / 2).min()) for t in scenarios.values())
    hi = max(float((t.data["x"] - t.data["length"] / 2).max()) for t in scenarios.values())
    grid = np.arange(np.floor(lo / GRID_M) * GRID_M, hi + GRID_M, GRID_M)
    times, laterals, owners = [], [], []
    for number, tracks in scenarios.items():
        for vid, g in tracks.data.groupby("vehicle_id", sort=True):
            s = (g["x"] - g["length"] / 2).to_numpy()
            if len(s) < 2 or not (np.diff(s) > 0).all():
                continue  # a stop or a reversal: passing times are not a function of position
            t = g["frame"].to_numpy() / tracks.fps
            on = (grid >= s[0]) & (grid <= s[-1])
            times.append(np.where(on, np.interp(grid, s, t), np.nan))
            laterals.append(np.where(on, np.interp(grid, s, g["y"].to_numpy()), np.nan))
            owners.append((number, int(vid)))
    return TrackSignatures(
        grid=grid,
        time=np.array(times).reshape(-1, len(grid)),
        lateral=np.array(laterals).reshape(-1, len(grid)),
        owners=pd.DataFrame(owners, columns=["scenario", "vehicle_id"]),
    )


def same_vehicle_pairs(sig: TrackSignatures) -> pd.DataFrame:
    """Pairs of tracks of different scenarios that are one physical vehicle (module doc).

    Returns
    -------
    DataFrame
        ``scenario_a, vehicle_a, scenario_b, vehicle_b, overlap_m, offset_s, offset_sd_s,
        lateral_rms_m, speed_variation_s`` (``offset_s``: clock of b minus clock of a).
    """
    n = len(sig.owners)
    scen = sig.owners["scenario"].to_numpy()
    rows = []
    min_points = int(np.ceil(MIN_OVERLAP_M / GRID_M)) + 1
    for i in range(n - 1):  # one vectorised comparison against all later tracks per track
        j = np.arange(i + 1, n)
        j = j[scen[j] != scen[i]]
        if j.size == 0:
            continue
        d_t = sig.time[j] - sig.time[i]
        d_y = sig.lateral[j] - sig.lateral[i]
        both = np.isfinite(d_t)
        count = both.sum(axis=1)
        enough = count >= min_points
        if not enough.any():
            continue
        j, d_t, d_y, both, count = j[enough], d_t[enough], d_y[enough], both[enough], count[enough]
        mean = np.nansum(d_t, axis=1) / count
        sd = np.sqrt(np.nansum((d_t - mean[:, None]) ** 2, axis=1) / count)
        rms = np.sqrt(np.nansum(d_y**2, axis=1) / count)
        close = (sd <= MAX_OFFSET_SD_S) & (rms <= MAX_LATERAL_RMS_M)
        for k in np.flatnonzero(close):
            on = both[k]
            x, t = sig.grid[on], sig.time[i][on]
            residual = t - np.polyval(np.polyfit(x, t, 1), x)
            variation = float(np.std(residual))
            overlap = float(x[-1] - x[0])
            if overlap < LONG_OVERLAP_M and variation < INFORMATIVE_RATIO * sd[k]:
                continue
            rows.append(
                (
                    int(scen[i]),
                    int(sig.owners["vehicle_id"].iloc[i]),
                    int(scen[j[k]]),
                    int(sig.owners["vehicle_id"].iloc[j[k]]),
                    overlap,
                    float(mean[k]),
                    float(sd[k]),
                    float(rms[k]),
                    variation,
                )
            )
    return pd.DataFrame(
        rows,
        columns=[
            "scenario_a",
            "vehicle_a",
            "scenario_b",
            "vehicle_b",
            "overlap_m",
            "offset_s",
            "offset_sd_s",
            "lateral_rms_m",
            "speed_variation_s",
        ],
    )


def scenario_groups(scenarios: list[int], pairs: pd.DataFrame) -> pd.Series:
    """Group of each scenario: connected components of "shares a vehicle with", numbered by
    their smallest scenario."""
    parent = {s: s for s in scenarios}

    def root(s: int) -> int:
        while parent[s] != s:
            parent[s] = parent[parent[s]]
            s = parent[s]
        return s

    for a, b in zip(pairs["scenario_a"], pairs["scenario_b"], strict=True):
        if a in parent and b in parent:
            ra, rb = root(int(a)), root(int(b))
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    return pd.Series({s: root(s) for s in scenarios}, name="group").sort_index()
