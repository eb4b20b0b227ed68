"""The ten trajectory features of the TDBM paper (Table I), exactly as DESIGN §4 defines them.

Work is split in two passes, both over whole arrays:

1. *per-frame quantities* for every row of the site: smoothed speed and jerks, the relative
   speed and gap to the leader, to the follower, to the adjacent lanes, the rate
   ``Σ_n max(0, (v - v_n) / max(dist, d_min))``, and the lane-following integrand. These use the
   whole track for their local context: the Savitzky–Golay window, the τ-second look-back, and
   the k-second rule that decides which lane-id changes are lane changes.
2. *aggregation* over windows (whole tracks, tumbling windows of ``window_s``, or any list of
   ``(vehicle_id, start_frame, end_frame)``): means over the frames where a quantity exists, and
   integrals as sums times ``1 / fps``. A window of ``n`` frames spans ``n / fps`` seconds
   (``t_end = (end_frame + 1) / fps``), so integrals grow with exactly that duration.

Neighbours are found from positions, never from a source's preceding/following fields, which
other sources lack or define differently: the leader is the nearest vehicle ahead in the same
lane in the same frame.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from analysis.keys import FEATURE_KEYS
from analysis.kinematics import _kinematics, track_bounds
from analysis.tracks import Tracks, lane_centre

__all__ = [
    "COUNT_COLUMNS",
    "FeatureParams",
    "MissingLateralWarning",
    "FrameQuantities",
    "aggregate",
    "compute_features",
    "default_windows",
    "frame_quantities",
    "lane_centres",
    "lane_change_rows",
    "missing_lateral_message",
    "tumbling_windows",
]

#: Frames each neighbour-dependent feature used, reported beside the features.
COUNT_COLUMNS: tuple[str, ...] = ("n_front", "n_back", "n_left", "n_right", "n_nei")


class MissingLateralWarning(UserWarning):
    """Issued when a source has no lateral positions, so ``j_l`` and ``s_center`` are NaN."""


def missing_lateral_message(source: str) -> str:
    """What :class:`MissingLateralWarning` says about ``source`` (the CLI prints the same)."""
    return (
        f"{source}: the lateral position is constant (not recorded), so j_l and s_center are "
        "NaN; distances place cars on nominal lane centres"
    )


@dataclass(frozen=True)
class FeatureParams:
    """Parameters of the feature definitions (DESIGN §4), each with its unit.

    Attributes
    ----------
    k_s : float, default 2.0
        Lane-change persistence [s]: a change of lane id counts only when the car stays at least
        this long in the new lane; ``s_C`` is masked within ±k of each change. 2 s covers the
        lateral motion of a normal lane change (about 4–6 s in all, centred on the crossing).
    tau_s : float, default 1.0
        Look-back of the lateral-motion term of ``s_center`` [s].
    mu_m : float, default 0.1
        Weight of plain off-centre driving in ``s_center`` [m]: an off-centre car scores
        ``μ·|offset|·T``, a weaving car adds its lateral motion on top.
    r_adj_m : float, default 50.0
        Longitudinal reach for ``v_left`` / ``v_right`` [m].
    r_nei_m : float, default 1609.0
        Radius of the neighbourhood of ``v_nei`` [m] (one mile, as in the paper).
    d_min_m : float, default 1.0
        Floor on the centre-to-centre distance in ``v_nei`` [m], so touching cars stay finite.
    smooth_window_s : float, default 1.5
        Savitzky–Golay window for every derivative [s].
    nominal_lane_width_m : float, default 3.7
        Lane width used to place cars laterally (on their lane centre) for distances when a
        source has no lateral position [m].
    lane_centres_m : tuple of (lane, y) pairs, optional
        Configured lane-centre geometry [m from the left edge]; by default each lane's centre
        is the median ``y`` of all cars in it.
    """

    k_s: float = 2.0
    tau_s: float = 1.0
    mu_m: float = 0.1
    r_adj_m: float = 50.0
    r_nei_m: float = 1609.0
    d_min_m: float = 1.0
    smooth_window_s: float = 1.5
    nominal_lane_width_m: float = 3.7
    lane_centres_m: tuple[tuple[int, float], ...] | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "lane_centres_m":
                continue
            value = getattr(self, f.name)
            lower_ok = value >= 0 if f.name == "mu_m" else value > 0
            if not (isinstance(value, int | float) and np.isfinite(value) and lower_ok):
                bound = "≥ 0" if f.name == "mu_m" else "> 0"
                raise ValueError(f"`{f.name}` must be a finite number {bound}; got {value!r}")


@dataclass(frozen=True)
class FrameQuantities:
    """Per-row quantities of one site, aligned with ``tracks.data`` (see module docstring)."""

    speed: np.ndarray  # [m/s]
    leader: np.ndarray  # row index of the leader found from positions, -1 if none
    abs_jx: np.ndarray  # |jerk along the lane| [m/s³]
    abs_jy: np.ndarray  # |lateral jerk| [m/s³]
    rel_front: np.ndarray  # v - v_leader [m/s], NaN without leader
    gap_front: np.ndarray  # leader's rear bumper - own front bumper [m], NaN without leader
    rel_back: np.ndarray  # v - v_follower [m/s], NaN without follower
    rel_left: np.ndarray  # mean v - v_n over lane - 1 within ±R_adj [m/s], NaN if none
    rel_right: np.ndarray  # same for lane + 1
    nei_rate: np.ndarray  # Σ_n max(0, (v - v_n) / max(dist, d_min)) [1/s]
    has_nei: np.ndarray  # bool: some other vehicle within R_nei
    center_integrand: np.ndarray  # |s_C| (μ + lateral motion over the last τ) [m²]
    change: np.ndarray  # bool: a lane change happens at this row


def _speed(tracks: Tracks, vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """Smoothed speed; as recorded on tracks too short for the filter (< 5 frames)."""
    speed = np.hypot(vx, vy)
    recorded = tracks.data["speed"].to_numpy()
    return np.where(np.isfinite(speed), speed, recorded)


@dataclass(frozen=True)
class _LaneIndex:
    """Rows sorted by (frame, lane, x) with a composite float key ``group·span + x``.

    Binary searches on the key find, for every row at once, vehicles of a given lane of the
    same frame within an x-range: the leader (first strictly ahead), the follower (last strictly
    behind), and the cars of the adjacent lanes within reach.
    """

    order: np.ndarray
    key_sorted: np.ndarray
    group: np.ndarray
    span: float
    x0: np.ndarray

    @classmethod
    def build(cls, frame: np.ndarray, lane: np.ndarray, x: np.ndarray, reach: float) -> _LaneIndex:
        n_lane = int(lane.max() - lane.min()) + 3
        lane0 = lane - lane.min() + 1  # ≥ 1, so lane0 ± 1 stays inside the frame's block
        group = frame.astype(np.int64) * n_lane + lane0
        x0 = x - x.min()
        span = float(x0.max()) + 2 * reach + 1.0
        key = group * span + x0
        order = np.argsort(key, kind="stable")
        return cls(order=order, key_sorted=key[order], group=group, span=span, x0=x0)

    def search(self, lane_offset: int, dx: float, side: str) -> np.ndarray:
        """Sorted position of ``x + dx`` in lane ``lane + lane_offset`` of each row's frame."""
        # Queries in key order are monotone, so each binary search starts from the last hit.
        target = (self.group[self.order] + lane_offset) * self.span + (self.x0[self.order] + dx)
        found = np.empty(len(target), dtype=np.int64)
        found[self.order] = np.searchsorted(self.key_sorted, target, side=side)  # type: ignore[call-overload]
        return found


def _leader_follower(
    index: _LaneIndex, x: np.ndarray, length: np.ndarray, speed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Leader row, relative speed to leader and follower, gap to the leader, from positions.

    The leader is the nearest vehicle strictly ahead in the same lane and frame, the follower
    the nearest strictly behind.
    """
    n = len(x)
    order, group_sorted = index.order, index.group[index.order]
    ahead = index.search(0, 0.0, "right")  # first key > own key
    behind = index.search(0, 0.0, "left") - 1  # last key < own key
    has_ahead = ahead < n
    has_ahead[has_ahead] = group_sorted[ahead[has_ahead]] == index.group[has_ahead]
    has_behind = behind >= 0
    has_behind[has_behind] = group_sorted[behind[has_behind]] == index.group[has_behind]
    leader = np.full(n, -1, dtype=np.int64)
    leader[has_ahead] = order[ahead[has_ahead]]
    follower = np.full(n, -1, dtype=np.int64)
    follower[has_behind] = order[behind[has_behind]]
    me, lead = np.flatnonzero(has_ahead), leader[has_ahead]
    rel_front = np.full(n, np.nan)
    gap = np.full(n, np.nan)
    rel_front[me] = speed[me] - speed[lead]
    gap[me] = x[lead] - length[lead] - x[me]
    rel_back = np.full(n, np.nan)
    rel_back[has_behind] = speed[has_behind] - speed[follower[has_behind]]
    return leader, rel_front, gap, rel_back


def _adjacent(index: _LaneIndex, speed: np.ndarray, r_adj: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``v - v_n`` over vehicles in lane - 1 (left) and lane + 1 (right) within ±r_adj.

    Prefix sums of the sorted speeds give each range's speed sum. The speeds are centred on
    their mean first, so the prefix sums stay small and their differences keep their digits.
    """
    mean_all = float(speed.mean())
    csum = np.concatenate(([0.0], np.cumsum(speed[index.order] - mean_all)))
    out = []
    for side in (-1, 1):
        lo = index.search(side, -r_adj, "left")
        hi = index.search(side, r_adj, "right")
        count = hi - lo
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_v = mean_all + (csum[hi] - csum[lo]) / count
        out.append(np.where(count > 0, speed - mean_v, np.nan))
    return out[0], out[1]


def _nei_rates(
    frame: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    *,
    r_nei: float,
    d_min: float,
    budget: int = 1 << 19,
    workers: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``Σ_n max(0, (v - v_n) / max(dist, d_min))`` over vehicles within ``r_nei``, per row.

    Frames are laid out as padded (frames × vehicles) blocks and the pairwise terms computed a
    chunk of consecutive frames at a time, each chunk padded only to its own busiest frame.
    ``budget`` pair entries per chunk (4 MiB of float64) keeps the temporaries in cache, which
    measured 2.7× faster than 16 MiB chunks. Chunks run on ``workers`` threads (numpy releases
    the GIL inside the array operations). The Python loop is over chunks, not frames or cars.
    """
    n = len(x)
    order = np.argsort(frame, kind="stable")
    f_sorted = frame[order]
    _, first, counts = np.unique(f_sorted, return_index=True, return_counts=True)
    slot = np.arange(n) - np.repeat(first, counts)
    frame_idx = np.repeat(np.arange(len(counts)), counts)
    everyone_in_reach = float(np.ptp(x)) ** 2 + float(np.ptp(y)) ** 2 <= r_nei**2
    rate_sorted = np.empty(n)
    has_sorted = np.empty(n, dtype=bool)

    chunks = []
    b = 0
    while b < len(counts):
        width = int(counts[b : b + max(1, budget // int(counts[b]) ** 2)].max())
        e = min(len(counts), b + max(1, budget // (width * width)))
        chunks.append((b, e, int(counts[b:e].max())))
        b = e

    def run(chunk: tuple[int, int, int]) -> None:
        b, e, width = chunk
        rows = slice(first[b], first[e - 1] + counts[e - 1])
        fi = frame_idx[rows] - b
        si = slot[rows]
        shape = (e - b, width)
        xs = np.zeros(shape)
        ys = np.zeros(shape)
        vs = np.full(shape, 1e30)  # padding: never slower than anyone, so it adds nothing
        src = order[rows]
        xs[fi, si] = x[src]
        ys[fi, si] = y[src]
        vs[fi, si] = speed[src]
        dx = xs[:, :, None] - xs[:, None, :]
        dy = ys[:, :, None] - ys[:, None, :]
        dist = np.sqrt(dx * dx + dy * dy)
        dv = vs[:, :, None] - vs[:, None, :]
        term = np.maximum(dv, 0.0) / np.maximum(dist, d_min)
        if everyone_in_reach:
            rate = term.sum(axis=2)
            has = np.repeat(counts[b:e] > 1, counts[b:e])
        else:
            within = dist <= r_nei
            rate = np.where(within, term, 0.0).sum(axis=2)
            valid = np.zeros(shape, dtype=bool)
            valid[fi, si] = True
            has = ((within & valid[:, None, :]).sum(axis=2) - 1)[fi, si] > 0
        rate_sorted[rows] = rate[fi, si]
        has_sorted[rows] = has

    workers = workers or min(2, os.cpu_count() or 1)
    if workers > 1 and len(chunks) > 1:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(run, chunks))
    else:
        for chunk in chunks:
            run(chunk)
    rate_out = np.empty(n)
    has_out = np.empty(n, dtype=bool)
    rate_out[order] = rate_sorted
    has_out[order] = has_sorted
    return rate_out, has_out


def _vehicle_frame_key(vehicle_id: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, int]:
    """An int64 key increasing with (vehicle, frame) in rows sorted that way, and its stride."""
    rank = np.cumsum(np.r_[0, vehicle_id[1:] != vehicle_id[:-1]])
    stride = int(frame.max() - frame.min()) + 1
    return rank * stride + (frame - frame.min()), stride


def lane_change_rows(
    vehicle_id: np.ndarray, frame: np.ndarray, lane: np.ndarray, *, min_frames: int
) -> np.ndarray:
    """Rows where a lane change happens under the k-second rule.

    Runs of one lane id are *stable* when they last at least ``min_frames`` frames, or when they
    touch the start or end of the track (their length is cut by the recording, so they get the
    benefit of the doubt). A lane change is a stable run whose lane differs from the previous
    stable run of the same vehicle; it happens at the first row of that run. Shorter runs
    between stable ones are flickers of the lane id and change nothing.

    Returns
    -------
    ndarray of bool, shape (n_rows,)
    """
    n = len(lane)
    new_vehicle = np.r_[True, vehicle_id[1:] != vehicle_id[:-1]]
    run_start = new_vehicle | np.r_[True, lane[1:] != lane[:-1]]
    starts = np.flatnonzero(run_start)
    ends = np.r_[starts[1:], n]
    duration = frame[ends - 1] - frame[starts] + 1
    first_of_track = new_vehicle[starts]
    last_of_track = np.r_[new_vehicle[starts[1:]], True]
    stable = (duration >= min_frames) | first_of_track | last_of_track
    s = starts[stable]
    same_vehicle = np.r_[False, vehicle_id[s[1:]] == vehicle_id[s[:-1]]]
    changed = same_vehicle & np.r_[False, lane[s[1:]] != lane[s[:-1]]]
    out = np.zeros(n, dtype=bool)
    out[s[changed]] = True
    return out


def lane_centres(tracks: Tracks, params: FeatureParams | None = None) -> pd.Series:
    """Centre ``y`` of each lane [m], indexed by lane: the configured geometry, or by default
    the median ``y`` of every row of the site in that lane (DESIGN §4)."""
    if params is not None and params.lane_centres_m is not None:
        return pd.Series(dict(params.lane_centres_m), dtype=np.float64)
    return tracks.data.groupby("lane")["y"].median()


def _center_integrand(
    tracks: Tracks, vy: np.ndarray, change: np.ndarray, params: FeatureParams
) -> np.ndarray:
    """``|s_C(t)| · (μ + ∫_{t-τ}^{t} |y'(u)| du)`` per row [m²]; its sum × dt is s_center."""
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    frame = d["frame"].to_numpy()
    lane = d["lane"].to_numpy()
    y = d["y"].to_numpy()
    dt = 1.0 / tracks.fps
    key, _ = _vehicle_frame_key(vid, frame)

    centres = lane_centres(tracks, params)
    y_l = centres.reindex(lane).to_numpy()
    if np.isnan(y_l).any():
        missing = sorted(set(lane[np.isnan(y_l)].tolist()))
        raise ValueError(f"`lane_centres_m` has no centre for lane(s) {missing}")

    # s_C = 0 within ±k of a lane change of the same vehicle (by frame, so gaps are honoured).
    k_frames = int(np.floor(params.k_s * tracks.fps + 1e-9))
    c = np.flatnonzero(change)
    masked = np.zeros(len(y) + 1, dtype=np.int64)
    lo = np.searchsorted(key, key[c] - k_frames, side="left")
    hi = np.searchsorted(key, key[c] + k_frames, side="right")
    lo = np.maximum(lo, np.searchsorted(vid, vid[c], side="left"))
    hi = np.minimum(hi, np.searchsorted(vid, vid[c], side="right"))
    np.add.at(masked, lo, 1)
    np.add.at(masked, hi, -1)
    in_mask = np.cumsum(masked[:-1]) > 0
    s_c = np.where(in_mask, 0.0, y - y_l)

    # Lateral distance moved over the last τ seconds: frames in (f - m, f] of the same vehicle.
    # s_∅' is the lateral velocity; the lane centre is constant between lane-id changes and its
    # jump at a change is not motion of the car.
    m = max(1, int(round(params.tau_s * tracks.fps)))
    moved = np.abs(vy) * dt
    finite = np.isfinite(moved)
    cs = np.concatenate(([0.0], np.cumsum(np.where(finite, moved, 0.0))))
    bad = np.concatenate(([0], np.cumsum(~finite)))
    start = np.searchsorted(key, key - (m - 1), side="left")
    start = np.maximum(start, np.searchsorted(vid, vid, side="left"))
    idx = np.arange(len(y)) + 1
    recent = cs[idx] - cs[start]
    recent = np.where(bad[idx] - bad[start] > 0, np.nan, recent)
    return np.abs(s_c) * (params.mu_m + recent)


def frame_quantities(tracks: Tracks, params: FeatureParams | None = None) -> FrameQuantities:
    """Every per-row quantity the features aggregate (see :class:`FrameQuantities`)."""
    params = params or FeatureParams()
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    frame = d["frame"].to_numpy()
    lane = d["lane"].to_numpy()
    x = d["x"].to_numpy()
    kin = _kinematics(tracks, params.smooth_window_s)
    speed = _speed(tracks, kin.vx, kin.vy)
    length = d["length"].to_numpy()
    index = _LaneIndex.build(frame, lane, x, params.r_adj_m)
    leader, rel_front, gap, rel_back = _leader_follower(index, x, length, speed)
    rel_left, rel_right = _adjacent(index, speed, params.r_adj_m)
    if tracks.has_lateral:
        y_dist = d["y"].to_numpy()
    else:
        # No lateral position: put every car on its lane's nominal centre for distances only.
        y_dist = lane_centre(lane, params.nominal_lane_width_m)
    # Centre to centre: x is the front bumper, the centre is half a length behind it.
    x_centre = x - length / 2
    nei_rate, has_nei = _nei_rates(
        frame, x_centre, y_dist, speed, r_nei=params.r_nei_m, d_min=params.d_min_m
    )
    min_frames = int(np.ceil(params.k_s * tracks.fps - 1e-9))
    change = lane_change_rows(vid, frame, lane, min_frames=min_frames)
    if tracks.has_lateral:
        abs_jy = np.abs(kin.jy)
        integrand = _center_integrand(tracks, kin.vy, change, params)
    else:
        abs_jy = np.full(len(x), np.nan)
        integrand = np.full(len(x), np.nan)
    return FrameQuantities(
        speed=speed,
        leader=leader,
        abs_jx=np.abs(kin.jx),
        abs_jy=abs_jy,
        rel_front=rel_front,
        gap_front=gap,
        rel_back=rel_back,
        rel_left=rel_left,
        rel_right=rel_right,
        nei_rate=nei_rate,
        has_nei=has_nei,
        center_integrand=integrand,
        change=change,
    )


def tumbling_windows(tracks: Tracks, window_s: float) -> pd.DataFrame:
    """Consecutive windows of ``window_s`` seconds from each vehicle's first frame.

    Only complete windows are kept, because windows being compared must have the same length
    (integrals grow with time); a track shorter than one window gives none.
    """
    n = int(round(window_s * tracks.fps))
    if n < 1:
        raise ValueError(
            f"`window_s` must be at least one frame (1/{tracks.fps} s); got {window_s}"
        )
    g = tracks.data.groupby("vehicle_id", sort=True)["frame"]
    first = g.min()
    last = g.max()
    count = ((last - first + 1) // n).to_numpy()
    vid = np.repeat(first.index.to_numpy(), count)
    j = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    start = np.repeat(first.to_numpy(), count) + j * n
    return pd.DataFrame({"vehicle_id": vid, "start_frame": start, "end_frame": start + n - 1})


def _segment_sum(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``values[lo:hi].sum()`` for every (lo, hi), summed directly (no prefix-sum cancellation)."""
    padded = np.append(values, 0.0)
    idx = np.column_stack((lo, hi)).ravel()
    sums = np.add.reduceat(padded, idx)[::2]
    return np.where(hi > lo, sums, 0.0)


def default_windows(tracks: Tracks, window_s: float | None) -> pd.DataFrame:
    """Whole tracks, or tumbling windows of ``window_s`` seconds when given."""
    if window_s is not None:
        return tumbling_windows(tracks, window_s)
    vid = tracks.data["vehicle_id"].to_numpy()
    frame = tracks.data["frame"].to_numpy()
    starts, ends = track_bounds(vid)
    return pd.DataFrame(
        {"vehicle_id": vid[starts], "start_frame": frame[starts], "end_frame": frame[ends - 1]}
    )


def compute_features(
    tracks: Tracks,
    *,
    params: FeatureParams | None = None,
    window_s: float | None = None,
    windows: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The ten features per vehicle, per tumbling window, or per given window.

    Parameters
    ----------
    tracks : Tracks
        One site.
    params : FeatureParams, optional
        Feature parameters (defaults documented on :class:`FeatureParams`).
    window_s : float, optional
        Length of tumbling windows [s]; one row per vehicle × complete window.
    windows : DataFrame, optional
        Explicit windows: columns ``vehicle_id``, ``start_frame``, ``end_frame`` (inclusive).
        Takes precedence over ``window_s``. Without either, each whole track is one window.

    Returns
    -------
    DataFrame
        ``location, vehicle_id, start_frame, end_frame, t_start, t_end`` [s], ``n_frames``, the
        ten :data:`~analysis.keys.FEATURE_KEYS` (NaN where undefined), ``lane_changes`` and
        :data:`COUNT_COLUMNS`. Units: speeds [m/s], ``v_nei`` [m/s · s / m = dimensionless
        integral of 1/s over time], ``s_front`` [m], jerks [m/s³], ``s_center`` [m²·s].

    Warns
    -----
    MissingLateralWarning
        When the source has no lateral positions (``j_l`` and ``s_center`` are then NaN).
    """
    params = params or FeatureParams()
    if not tracks.has_lateral:
        warnings.warn(missing_lateral_message(tracks.source), MissingLateralWarning, stacklevel=2)
    if windows is None:
        windows = default_windows(tracks, window_s)
    return aggregate(tracks, frame_quantities(tracks, params), windows)


def aggregate(tracks: Tracks, q: FrameQuantities, windows: pd.DataFrame) -> pd.DataFrame:
    """The feature table of ``windows`` from per-frame quantities (second pass, see module doc).

    Parameters
    ----------
    tracks : Tracks
        The site the quantities belong to (row for row).
    q : FrameQuantities
        From :func:`frame_quantities` (or assembled from partitions by :mod:`analysis.scale`).
    windows : DataFrame
        ``vehicle_id``, ``start_frame``, ``end_frame`` (inclusive).
    """
    lo, hi = _window_rows(tracks, windows)
    dt = 1.0 / tracks.fps
    n_frames = hi - lo

    def mean_where(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ok = np.isfinite(values)
        total = _segment_sum(np.where(ok, values, 0.0), lo, hi)
        count = _segment_sum(ok.astype(np.float64), lo, hi)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, total / count, np.nan), count.astype(np.int64)

    def mean_all(values: np.ndarray) -> np.ndarray:
        """Mean that is NaN if any frame lacks the value (a missing jerk is not a zero jerk)."""
        m, count = mean_where(values)
        return np.where(count == n_frames, m, np.nan)

    v_front, n_front = mean_where(q.rel_front)
    v_back, n_back = mean_where(q.rel_back)
    v_left, n_left = mean_where(q.rel_left)
    v_right, n_right = mean_where(q.rel_right)
    s_front, _ = mean_where(q.gap_front)
    center = _segment_sum(np.nan_to_num(q.center_integrand, nan=0.0), lo, hi) * dt
    center_ok = _segment_sum(np.isfinite(q.center_integrand).astype(np.float64), lo, hi)
    out = pd.DataFrame(
        {
            "location": tracks.location,
            "vehicle_id": windows["vehicle_id"].to_numpy(np.int64),
            "start_frame": windows["start_frame"].to_numpy(np.int64),
            "end_frame": windows["end_frame"].to_numpy(np.int64),
            "t_start": windows["start_frame"].to_numpy() / tracks.fps,
            "t_end": (windows["end_frame"].to_numpy() + 1) / tracks.fps,
            "n_frames": n_frames,
            "v_front": v_front,
            "v_back": v_back,
            "v_left": v_left,
            "v_right": v_right,
            "v_nei": _segment_sum(q.nei_rate, lo, hi) * dt,
            "v_avg": mean_all(q.speed),
            "s_front": s_front,
            "j_l": mean_all(q.abs_jy),
            "j_p": mean_all(q.abs_jx),
            "s_center": np.where(center_ok == n_frames, center, np.nan),
            "lane_changes": _segment_sum(q.change.astype(np.float64), lo, hi).astype(np.int64),
            "n_front": n_front,
            "n_back": n_back,
            "n_left": n_left,
            "n_right": n_right,
            "n_nei": _segment_sum(q.has_nei.astype(np.float64), lo, hi).astype(np.int64),
        }
    )
    assert tuple(out.columns[7:17]) == FEATURE_KEYS
    return out


def _window_rows(tracks: Tracks, windows: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Row range [lo, hi) of each window in ``tracks.data``; errors name the bad window."""
    missing = {"vehicle_id", "start_frame", "end_frame"} - set(windows.columns)
    if missing:
        raise ValueError(
            f"`windows` lacks column(s) {sorted(missing)}; expected vehicle_id, "
            "start_frame, end_frame"
        )
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    frame = d["frame"].to_numpy()
    w_vid = windows["vehicle_id"].to_numpy(np.int64)
    w_start = windows["start_frame"].to_numpy(np.int64)
    w_end = windows["end_frame"].to_numpy(np.int64)
    v_lo = np.searchsorted(vid, w_vid, side="left")
    v_hi = np.searchsorted(vid, w_vid, side="right")
    unknown = v_hi == v_lo
    if unknown.any():
        i = int(np.flatnonzero(unknown)[0])
        raise ValueError(f"window {i}: vehicle {w_vid[i]} is not in {tracks.source}")
    if (w_end < w_start).any():
        i = int(np.flatnonzero(w_end < w_start)[0])
        raise ValueError(f"window {i}: end_frame {w_end[i]} is before start_frame {w_start[i]}")
    key, stride = _vehicle_frame_key(vid, frame)
    rank = key[v_lo] // stride
    base = rank * stride - frame.min()
    lo = np.searchsorted(key, base + w_start, side="left")
    hi = np.searchsorted(key, base + w_end, side="right")
    lo = np.clip(lo, v_lo, v_hi)
    hi = np.clip(hi, v_lo, v_hi)
    empty = hi <= lo
    if empty.any():
        i = int(np.flatnonzero(empty)[0])
        raise ValueError(
            f"window {i}: vehicle {w_vid[i]} has no frames in [{w_start[i]}, {w_end[i]}]"
        )
    return lo, hi
