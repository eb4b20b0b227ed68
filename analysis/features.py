"""Trajectory features: the paper's ten (Table I, DESIGN §4) and the extended set.

Two named sets (:data:`analysis.keys.FEATURE_SETS`): ``paper``, the ten of the paper, and
``extended``, the ten plus headway, time-to-collision, acceleration, rate and closest-approach
features (definitions with units in ``docs/trajectory_core.md``). The extended quantities are
computed only when that set is asked for, so the paper path does no extra work.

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
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.keys import DEFAULT_FEATURE_SET, EXTENDED_KEYS, feature_keys
from analysis.kinematics import DEFAULT_MAX_GAP_S, _kinematics, track_bounds
from analysis.road import DEFAULT_LANE_WIDTH, Road, front_to_centre
from analysis.tracks import Tracks

__all__ = [
    "COUNT_COLUMNS",
    "HARD_BRAKE_MPS2",
    "THW_CAP_S",
    "THW_MIN_SPEED_MPS",
    "THW_SHORT_S",
    "TTC_CAP_S",
    "TTC_CRITICAL_S",
    "FeatureParams",
    "FrameQuantities",
    "MissingLateralWarning",
    "MissingLengthWarning",
    "aggregate",
    "compute_features",
    "default_windows",
    "frame_quantities",
    "lane_centres",
    "lane_change_rows",
    "missing_lateral_message",
    "missing_length_message",
    "tumbling_windows",
    "vehicles_without_length",
    "warn_missing_lengths",
]

#: Frames each neighbour-dependent feature used, reported beside the features.
COUNT_COLUMNS: tuple[str, ...] = ("n_front", "n_back", "n_left", "n_right", "n_nei")

#: Threshold of ``thw_lt1`` [s] (the key names it).
THW_SHORT_S = 1.0
#: Threshold of ``tet3``, the time exposed to a time to collision below it [s] (the key names it).
TTC_CRITICAL_S = 3.0
#: ``hard_brake_rate`` counts braking harder than this, ``a_x < -HARD_BRAKE_MPS2`` [m/s²].
HARD_BRAKE_MPS2 = 3.0
#: Time headway is capped here [s]: beyond it a leader no longer constrains the follower, and
#: one far leader at a crawl (100 m at 2 m/s = 50 s) would otherwise dominate ``thw_mean``.
THW_CAP_S = 10.0
#: Time to collision is capped here [s], and is this value when not closing.
TTC_CAP_S = 20.0
#: Below this speed [m/s] a car has no time headway (gap / speed grows without bound).
THW_MIN_SPEED_MPS = 1.0


class MissingLateralWarning(UserWarning):
    """Issued when a source has no lateral positions, so ``j_l`` and ``s_center`` are NaN."""


class MissingLengthWarning(UserWarning):
    """Issued when vehicles have no recorded length (0): their gaps are front to front.

    ``s_front`` (and the headway and time to collision built on it) is then the distance from
    the follower's front bumper to the leader's *front* bumper, not to its rear bumper. The
    rows concerned carry ``lengths_missing = True`` in the feature table.
    """


def missing_length_message(source: str, n_missing: int, n_vehicles: int) -> str:
    """What :class:`MissingLengthWarning` says about ``source`` (the CLI prints the same)."""
    return (
        f"{source}: {n_missing} of {n_vehicles} vehicles have no length (0), so gaps to them "
        "(s_front, and the headway and TTC built on it) are front bumper to front bumper, not "
        "bumper to bumper; the rows concerned have lengths_missing = True"
    )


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
    lane_width : float, default :data:`analysis.road.DEFAULT_LANE_WIDTH` (3.7)
        Lane width used to place cars laterally (on their lane centre) for distances when a
        source has no lateral position [m]. Spelled as the road's own ``lane_width`` (the road
        vocabulary has no unit suffix: docs/road.md, "Names").
    lane_centres_m : tuple of (lane, y) pairs, optional
        Configured lane-centre geometry [m from the left edge]; by default each lane's centre
        is the median ``y`` of all cars in it.
    max_gap_s : float, default 0.5
        Gaps in a track of up to this many seconds of missing frames are interpolated for the
        derivative filter only; longer gaps split the track (:mod:`analysis.kinematics`) [s].
    """

    k_s: float = 2.0
    tau_s: float = 1.0
    mu_m: float = 0.1
    r_adj_m: float = 50.0
    r_nei_m: float = 1609.0
    d_min_m: float = 1.0
    smooth_window_s: float = 1.5
    lane_width: float = DEFAULT_LANE_WIDTH
    lane_centres_m: tuple[tuple[int, float], ...] | None = None
    max_gap_s: float = DEFAULT_MAX_GAP_S

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "lane_centres_m":
                continue
            value = getattr(self, f.name)
            may_be_zero = f.name in ("mu_m", "max_gap_s")
            lower_ok = value >= 0 if may_be_zero else value > 0
            if not (isinstance(value, int | float) and np.isfinite(value) and lower_ok):
                bound = "≥ 0" if may_be_zero else "> 0"
                raise InputError(f"`{f.name}` must be a finite number {bound}; got {value!r}")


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
    no_length: np.ndarray  # bool: own or leader's length unknown (0): gaps are front to front
    # Frames each row stands for (1, or up to the next row across a filled gap); None when no
    # track has a gap, which keeps the common path exactly as before.
    span: np.ndarray | None = None
    # Extended set only (None for the paper set):
    ax: np.ndarray | None = None  # acceleration along the lane [m/s²]
    ay: np.ndarray | None = None  # lateral acceleration [m/s²], NaN without lateral data
    thw: np.ndarray | None = None  # time headway min(max(gap, 0)/v, cap) [s], NaN if undefined
    ttc: np.ndarray | None = None  # time to collision with the leader, capped [s], NaN no leader
    brake_onset: np.ndarray | None = None  # bool: a hard-braking run starts at this row
    d_nei: np.ndarray | None = None  # gap between outlines to the nearest vehicle [m], NaN alone
    ttc2d: np.ndarray | None = None  # first outline contact with any other car, capped [s]
    act: np.ndarray | None = None  # anticipated collision time, capped [s], NaN alone
    drac: np.ndarray | None = None  # deceleration rate to avoid the crash [m/s²], NaN alone
    brake_follower: np.ndarray | None = None  # bool: a hard-braking onset, follower within 1 s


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
    group_sorted: np.ndarray
    x0_sorted: np.ndarray
    has_ties: bool  # two rows share a key: same frame, lane and x

    @classmethod
    def build(cls, frame: np.ndarray, lane: np.ndarray, x: np.ndarray, reach: float) -> _LaneIndex:
        n_lane = int(lane.max() - lane.min()) + 3
        lane0 = lane - lane.min() + 1  # ≥ 1, so lane0 ± 1 stays inside the frame's block
        group = frame.astype(np.int64) * n_lane + lane0
        x0 = x - x.min()
        span = float(x0.max()) + 2 * reach + 1.0
        key = group * span + x0
        order = np.argsort(key, kind="stable")
        key_sorted = key[order]
        return cls(
            order=order,
            key_sorted=key_sorted,
            group=group,
            span=span,
            x0=x0,
            group_sorted=group[order],
            x0_sorted=x0[order],
            has_ties=bool((key_sorted[1:] == key_sorted[:-1]).any()),
        )

    def search(self, lane_offset: int, dx: float, side: str) -> np.ndarray:
        """For each row in key order, the sorted position of ``x + dx`` in lane
        ``lane + lane_offset`` of its frame (results stay in key order: callers gather
        sequentially and scatter once, at the end)."""
        n = len(self.order)
        if lane_offset == 0 and dx == 0.0 and not self.has_ties:
            # Each row's own key, all keys distinct: the answer is its own sorted position
            # (side="left") or the next one (side="right"); no search needed.
            return np.arange(n) + (1 if side == "right" else 0)
        # Queries in key order are monotone, so each binary search starts from the last hit.
        target = (self.group_sorted + lane_offset) * self.span + (self.x0_sorted + dx)
        return np.searchsorted(self.key_sorted, target, side=side)  # type: ignore[call-overload]

    def unsort(self, values: np.ndarray) -> np.ndarray:
        """Values given in key order, back in row order."""
        out = np.empty_like(values)
        out[self.order] = values
        return out


def _leader_follower(
    index: _LaneIndex, x: np.ndarray, length: np.ndarray, speed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Leader row, relative speed to leader and follower, gap to the leader, from positions.

    The leader is the nearest vehicle strictly ahead in the same lane and frame, the follower
    the nearest strictly behind. Computed in key order, then put back in row order.
    """
    n = len(x)
    order, group = index.order, index.group_sorted
    speed_s, x_s, length_s = speed[order], x[order], length[order]
    ahead = index.search(0, 0.0, "right")  # first key > own key
    behind = index.search(0, 0.0, "left") - 1  # last key < own key
    ahead_c = np.minimum(ahead, n - 1)
    behind_c = np.maximum(behind, 0)
    has_ahead = (ahead < n) & (group[ahead_c] == group)
    has_behind = (behind >= 0) & (group[behind_c] == group)
    leader = np.where(has_ahead, order[ahead_c], -1)
    rel_front = np.where(has_ahead, speed_s - speed_s[ahead_c], np.nan)
    gap = np.where(has_ahead, x_s[ahead_c] - length_s[ahead_c] - x_s, np.nan)
    rel_back = np.where(has_behind, speed_s - speed_s[behind_c], np.nan)
    return index.unsort(leader), index.unsort(rel_front), index.unsort(gap), index.unsort(rel_back)


def _adjacent(index: _LaneIndex, speed: np.ndarray, r_adj: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``v - v_n`` over vehicles in lane - 1 (left) and lane + 1 (right) within ±r_adj.

    Prefix sums of the sorted speeds give each range's speed sum. The speeds are centred on
    their mean first, so the prefix sums stay small and their differences keep their digits.
    """
    mean_all = float(speed.mean())
    speed_s = speed[index.order]
    csum = np.concatenate(([0.0], np.cumsum(speed_s - mean_all)))
    out = []
    for side in (-1, 1):
        lo = index.search(side, -r_adj, "left")
        hi = index.search(side, r_adj, "right")
        count = hi - lo
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_v = mean_all + (csum[hi] - csum[lo]) / count
        out.append(index.unsort(np.where(count > 0, speed_s - mean_v, np.nan)))
    return out[0], out[1]


def _nei_rates(
    frame: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    *,
    r_nei: float,
    d_min: float,
    sizes: tuple[np.ndarray, np.ndarray] | None = None,
    budget: int = 1 << 20,
    block: int = 32,
    workers: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``Σ_n max(0, (v - v_n) / max(dist, d_min))`` over vehicles within ``r_nei``, per row.

    With ``sizes`` = (lengths, widths) [m] it also returns, per row, the gap between the
    outlines (axis-aligned rectangles of the road frame centred on ``x, y``) to the nearest
    other vehicle of the frame [m], NaN when alone (the extended feature ``d_nei_min``).

    Frames are laid out as padded (frames × vehicles) arrays, each frame's vehicles in order of
    decreasing speed, and the pairwise terms computed a chunk of about ``budget`` pair entries
    (consecutive frames) at a time, each chunk padded only to its own busiest frame. In speed
    order a pair (i, j) with i before j adds ``(v_i - v_j) / max(dist, d_min)`` to i's rate and
    nothing to j's, so each unordered pair is computed once: the vehicle slots are cut into
    blocks of ``block``, and only block pairs (I, J) with I ≤ J are evaluated (the diagonal ones
    keep the ``max(0, ·)``; the outline gap, being symmetric, updates the nearest of both). That
    is about half the pairs, in operands of a few hundred kB that stay in cache; it measured
    1.5× faster than all pairs at once. Padding slots sit at ``x = inf``, so their distance and
    gap are infinite and their terms exactly zero. Chunks run on ``workers`` threads (numpy
    releases the GIL inside the array operations). The Python loops are over chunks and block
    pairs, not frames or cars.
    """
    n = len(x)
    slots = _FrameSlots.build(frame, speed)
    everyone_in_reach = float(np.ptp(x)) ** 2 + float(np.ptp(y)) ** 2 <= r_nei**2
    rate_sorted = np.empty(n)
    has_sorted = np.empty(n, dtype=bool)
    gap_sorted = np.empty(n) if sizes is not None else None

    def run(chunk: tuple[int, int, int]) -> None:
        b, e, _ = chunk
        p = _PaddedChunk.build(slots, chunk, x, y, speed, sizes)
        rate, within_count, nearest = _chunk_pair_sums(
            p, r_nei=r_nei, d_min=d_min, block=block, count_within=not everyone_in_reach
        )
        rate_sorted[p.rows] = rate[p.fi, p.si]
        if within_count is None:
            has_sorted[p.rows] = np.repeat(slots.counts[b:e] > 1, slots.counts[b:e])
        else:
            has_sorted[p.rows] = within_count[p.fi, p.si] > 1  # each row is within its reach
        if gap_sorted is not None:
            assert nearest is not None
            gap2_row = nearest[p.fi, p.si]
            gap_sorted[p.rows] = np.where(np.isfinite(gap2_row), np.sqrt(gap2_row), np.nan)

    chunks = slots.chunks(budget)
    workers = workers or min(2, os.cpu_count() or 1)
    if workers > 1 and len(chunks) > 1:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(run, chunks))
    else:
        for chunk in chunks:
            run(chunk)
    order = slots.order
    rate_out = np.empty(n)
    has_out = np.empty(n, dtype=bool)
    rate_out[order] = rate_sorted
    has_out[order] = has_sorted
    gap_out = None
    if gap_sorted is not None:
        gap_out = np.empty(n)
        gap_out[order] = gap_sorted
    return rate_out, has_out, gap_out


@dataclass(frozen=True)
class _FrameSlots:
    """Rows sorted by frame, then by decreasing speed (``order``), and each sorted row's place
    in the padded (frames × vehicles) layout of :func:`_nei_rates`: its frame (``frame_idx``,
    counted from 0) and its slot in that frame (``slot``). ``first`` and ``counts`` are each
    frame's first sorted row and its number of rows."""

    order: np.ndarray
    first: np.ndarray
    counts: np.ndarray
    slot: np.ndarray
    frame_idx: np.ndarray

    @classmethod
    def build(cls, frame: np.ndarray, speed: np.ndarray) -> _FrameSlots:
        n = len(frame)
        order = np.lexsort((-speed, frame))
        f_sorted = frame[order]
        first = np.flatnonzero(np.r_[True, f_sorted[1:] != f_sorted[:-1]])
        counts = np.diff(np.r_[first, n])
        slot = np.arange(n) - np.repeat(first, counts)
        frame_idx = np.repeat(np.arange(len(counts)), counts)
        return cls(order=order, first=first, counts=counts, slot=slot, frame_idx=frame_idx)

    def chunks(self, budget: int) -> list[tuple[int, int, int]]:
        """(first frame, end frame, width) of consecutive frames holding about ``budget``
        pair entries each, the width being the chunk's busiest frame."""
        counts = self.counts
        chunks = []
        b = 0
        while b < len(counts):
            width = int(counts[b : b + max(1, budget // int(counts[b]) ** 2)].max())
            e = min(len(counts), b + max(1, budget // (width * width)))
            chunks.append((b, e, int(counts[b:e].max())))
            b = e
        return chunks


@dataclass(frozen=True)
class _PaddedChunk:
    """One chunk of frames as padded (frames × width) arrays: centre ``xs`` (``inf`` in
    padding slots), ``ys``, speed ``vs`` and, when sizes are given, half length and width; and
    the sorted rows it holds (``rows``) with their frame ``fi`` and slot ``si`` in it."""

    rows: slice
    fi: np.ndarray
    si: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    vs: np.ndarray
    half_l: np.ndarray | None
    half_w: np.ndarray | None

    @classmethod
    def build(
        cls,
        slots: _FrameSlots,
        chunk: tuple[int, int, int],
        x: np.ndarray,
        y: np.ndarray,
        speed: np.ndarray,
        sizes: tuple[np.ndarray, np.ndarray] | None,
    ) -> _PaddedChunk:
        b, e, width = chunk
        rows = slice(slots.first[b], slots.first[e - 1] + slots.counts[e - 1])
        fi = slots.frame_idx[rows] - b
        si = slots.slot[rows]
        src = slots.order[rows]

        def padded(values: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((e - b, width), fill)
            out[fi, si] = values[src]
            return out

        half_l = half_w = None
        if sizes is not None:
            # halved after padding: only the chunk's rows, not the whole column, per chunk
            half_l = padded(sizes[0], 0.0) / 2
            half_w = padded(sizes[1], 0.0) / 2
        return cls(
            rows, fi, si, padded(x, np.inf), padded(y, 0.0), padded(speed, 0.0), half_l, half_w
        )


def _chunk_pair_sums(
    p: _PaddedChunk, *, r_nei: float, d_min: float, block: int, count_within: bool
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Per slot of one chunk: the rate sum, the count of cars within ``r_nei`` (when
    ``count_within``) and the squared outline gap to the nearest other car (with sizes), over
    the block pairs I ≤ J of :func:`_nei_rates`."""
    shape = p.xs.shape
    width = shape[1]
    xs, ys, vs = p.xs, p.ys, p.vs
    rate = np.zeros(shape)
    within_count = np.zeros(shape, dtype=np.int64) if count_within else None
    # squared outline gap to the nearest other car
    nearest = np.full(shape, np.inf) if p.half_l is not None else None
    edges = [*range(0, width, block), width]
    blocks = [slice(lo, hi) for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    with np.errstate(invalid="ignore"):  # padding minus padding: inf - inf, never read
        for a, bi in enumerate(blocks):
            xi, yi, vi = xs[:, bi, None], ys[:, bi, None], vs[:, bi, None]
            for bj in blocks[a:]:
                dx = xi - xs[:, None, bj]
                dy = yi - ys[:, None, bj]
                if nearest is not None:
                    _update_nearest(p, nearest, bi, bj, dx, dy)
                dist = np.multiply(dx, dx, out=dx)
                dy *= dy
                dist += dy
                np.sqrt(dist, out=dist)
                term = np.subtract(vi, vs[:, None, bj], out=dy)
                if bj is bi:
                    np.maximum(term, 0.0, out=term)
                if within_count is not None:
                    within = dist <= r_nei
                    term *= within
                    within_count[:, bi] += within.sum(axis=2)
                    if bj is not bi:
                        within_count[:, bj] += within.sum(axis=1)
                np.maximum(dist, d_min, out=dist)
                term /= dist
                rate[:, bi] += term.sum(axis=2)
    return rate, within_count, nearest


def _update_nearest(
    p: _PaddedChunk,
    nearest: np.ndarray,
    bi: slice,
    bj: slice,
    dx: np.ndarray,
    dy: np.ndarray,
) -> None:
    """Lower ``nearest`` (squared outline gaps) of both blocks by the pairs of (``bi``, ``bj``),
    whose centre offsets are ``dx``, ``dy``: the gap is symmetric, so one pass serves both."""
    assert p.half_l is not None and p.half_w is not None
    half_l, half_w = p.half_l, p.half_w
    gx = np.maximum(np.abs(dx) - (half_l[:, bi, None] + half_l[:, None, bj]), 0.0)
    gy = np.maximum(np.abs(dy) - (half_w[:, bi, None] + half_w[:, None, bj]), 0.0)
    gap2 = gx * gx + gy * gy
    if bj is bi:  # a car is not its own neighbour
        diag = np.arange(bi.stop - bi.start)
        gap2[:, diag, diag] = np.inf
    np.minimum(nearest[:, bi], gap2.min(axis=2), out=nearest[:, bi])
    if bj is not bi:
        np.minimum(nearest[:, bj], gap2.min(axis=1), out=nearest[:, bj])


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
    tracks: Tracks,
    vy: np.ndarray,
    change: np.ndarray,
    params: FeatureParams,
    span: np.ndarray | None = None,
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
        raise InputError(f"`lane_centres_m` has no centre for lane(s) {missing}")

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
    if span is not None:  # a row across a filled gap moved for all the frames it stands for
        moved = moved * span
    finite = np.isfinite(moved)
    cs = np.concatenate(([0.0], np.cumsum(np.where(finite, moved, 0.0))))
    bad = np.concatenate(([0], np.cumsum(~finite)))
    start = np.searchsorted(key, key - (m - 1), side="left")
    start = np.maximum(start, np.searchsorted(vid, vid, side="left"))
    idx = np.arange(len(y)) + 1
    recent = cs[idx] - cs[start]
    recent = np.where(bad[idx] - bad[start] > 0, np.nan, recent)
    return np.abs(s_c) * (params.mu_m + recent)


def frame_quantities(
    tracks: Tracks,
    params: FeatureParams | None = None,
    *,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> FrameQuantities:
    """Every per-row quantity that the features of ``feature_set`` aggregate."""
    params = params or FeatureParams()
    extended = _is_extended(feature_set)
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    frame = d["frame"].to_numpy()
    lane = d["lane"].to_numpy()
    x = d["x"].to_numpy()
    kin = _kinematics(tracks, params.smooth_window_s, params.max_gap_s)
    speed = _speed(tracks, kin.vx, kin.vy)
    length = d["length"].to_numpy()
    y_dist = _distance_y(tracks, lane, params)
    # Centre to centre: x is the front bumper, the centre is half a length behind it.
    x_centre, _ = front_to_centre(x, 0.0, length)
    # v_nei's pairwise terms are most of the work; they run in the background (numpy releases
    # the GIL) while the other quantities are computed, so both cores stay busy.
    with ThreadPoolExecutor(1) as background:
        nei = background.submit(
            _nei_rates,
            frame,
            x_centre,
            y_dist,
            speed,
            r_nei=params.r_nei_m,
            d_min=params.d_min_m,
            sizes=(length, d["width"].to_numpy()) if extended else None,
        )
        index = _LaneIndex.build(frame, lane, x, params.r_adj_m)
        leader, rel_front, gap, rel_back = _leader_follower(index, x, length, speed)
        rel_left, rel_right = _adjacent(index, speed, params.r_adj_m)
        min_frames = int(np.ceil(params.k_s * tracks.fps - 1e-9))
        change = lane_change_rows(vid, frame, lane, min_frames=min_frames)
        if tracks.has_lateral:
            abs_jy = np.abs(kin.jy)
            integrand = _center_integrand(tracks, kin.vy, change, params, kin.span)
        else:
            abs_jy = np.full(len(x), np.nan)
            integrand = np.full(len(x), np.nan)
        nei_rate, has_nei, d_nei = nei.result()
    extra: dict[str, np.ndarray | None] = {}
    if extended:
        extra = _extended_quantities(
            vid=vid,
            speed=speed,
            gap=gap,
            rel_front=rel_front,
            ax=kin.ax,
            ay=kin.ay if tracks.has_lateral else np.full(len(x), np.nan),
        )
        extra["d_nei"] = d_nei
        extra.update(
            _interaction(tracks, frame, x_centre, y_dist, speed, kin.vx, kin.vy, length, leader)
        )
        assert extra["thw"] is not None and extra["brake_onset"] is not None
        extra["brake_follower"] = _follower_close(leader, extra["thw"]) & extra["brake_onset"]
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
        no_length=_no_length(length, leader),
        span=kin.span,
        **extra,
    )


def _distance_y(tracks: Tracks, lane: np.ndarray, params: FeatureParams) -> np.ndarray:
    """Lateral position [m] for distances: the recorded ``y``, or without lateral positions
    every car on its lane's nominal centre (for distances only)."""
    if tracks.has_lateral:
        return tracks.data["y"].to_numpy()
    return Road(lanes=max(1, int(lane.max())), lane_width=params.lane_width).lane_centre(lane)


def _no_length(length: np.ndarray, leader: np.ndarray) -> np.ndarray:
    """Rows whose own length, or whose leader's, is not recorded (their gap is front to
    front)."""
    no_length = length <= 0
    if no_length.any():
        has_leader = leader >= 0
        no_length[has_leader] |= length[leader[has_leader]] <= 0
    return no_length


def _interaction(
    tracks: Tracks,
    frame: np.ndarray,
    x_centre: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    length: np.ndarray,
    leader: np.ndarray,
) -> dict[str, np.ndarray | None]:
    """2-D TTC, ACT and DRAC of every row (:mod:`analysis.interaction`)."""
    from analysis.interaction import interaction_measures

    # A track too short for the filter has no smoothed velocity: its recorded speed, along x.
    vx = np.where(np.isfinite(vx), vx, speed)
    vy = vy if tracks.has_lateral else np.zeros(len(vx))  # cars on nominal lane centres
    out = interaction_measures(
        frame, x_centre, y, vx, vy, length, tracks.data["width"].to_numpy(), cap=TTC_CAP_S
    )
    return {"ttc2d": out["ttc2d"], "act": out["act"], "drac": out["drac"]}


def _follower_close(leader: np.ndarray, thw: np.ndarray) -> np.ndarray:
    """Rows whose follower (the car that has this row as its leader) is within
    :data:`THW_SHORT_S` of time headway behind it."""
    close = np.zeros(len(leader), dtype=bool)
    follows = (leader >= 0) & (np.nan_to_num(thw, nan=np.inf) < THW_SHORT_S)
    close[leader[follows]] = True
    return close


def _is_extended(feature_set: str) -> bool:
    feature_keys(feature_set)  # a clear error for an unknown name
    return feature_set == "extended"


def _extended_quantities(
    *,
    vid: np.ndarray,
    speed: np.ndarray,
    gap: np.ndarray,
    rel_front: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
) -> dict[str, np.ndarray | None]:
    """Per-row headway, time to collision and hard-braking onsets (extended set).

    A negative gap (the car ahead in the same lane overlapping ours, e.g. alongside in SUMO's
    sublane model) counts as zero: the headway is 0 and, when closing, so is the TTC.
    """
    has_leader = np.isfinite(gap)
    bumper_gap = np.maximum(gap, 0.0)  # NaN stays NaN
    moving = speed >= THW_MIN_SPEED_MPS
    with np.errstate(invalid="ignore", divide="ignore"):
        thw = np.where(has_leader & moving, np.minimum(bumper_gap / speed, THW_CAP_S), np.nan)
        closing = has_leader & (rel_front > 0)
        ttc = np.where(closing, np.minimum(bumper_gap / rel_front, TTC_CAP_S), TTC_CAP_S)
    ttc = np.where(has_leader, ttc, np.nan)
    braking = np.nan_to_num(ax, nan=0.0) < -HARD_BRAKE_MPS2
    continued = np.r_[False, braking[:-1] & (vid[1:] == vid[:-1])]
    return {"ax": ax, "ay": ay, "thw": thw, "ttc": ttc, "brake_onset": braking & ~continued}


def tumbling_windows(tracks: Tracks, window_s: float) -> pd.DataFrame:
    """Consecutive windows of ``window_s`` seconds from each vehicle's first frame.

    Only complete windows are kept, because windows being compared must have the same length
    (integrals grow with time); a track shorter than one window gives none.
    """
    n = int(round(window_s * tracks.fps))
    if n < 1:
        raise InputError(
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
    feature_set: str = DEFAULT_FEATURE_SET,
) -> pd.DataFrame:
    """The features of ``feature_set`` per vehicle, per tumbling window, or per given window.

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
    feature_set : {"paper", "extended"}, default "paper"
        Which named set (:data:`analysis.keys.FEATURE_SETS`) to compute.

    Returns
    -------
    DataFrame
        ``location, vehicle_id, start_frame, end_frame, t_start, t_end`` [s], ``n_frames``, the
        keys of the set (the ten :data:`~analysis.keys.FEATURE_KEYS` first; NaN where
        undefined), ``lane_changes``, :data:`COUNT_COLUMNS` and ``lengths_missing``. Units:
        speeds [m/s], ``v_nei`` [m/s · s / m = dimensionless integral of 1/s over time],
        ``s_front`` [m], jerks [m/s³], ``s_center`` [m²·s]; the extended keys' units are in
        ``docs/trajectory_core.md``.

    Warns
    -----
    MissingLateralWarning
        When the source has no lateral positions (``j_l`` and ``s_center`` are then NaN).
    MissingLengthWarning
        When some vehicles have no length, so gaps to them are front to front.
    """
    params = params or FeatureParams()
    feature_keys(feature_set)
    if not tracks.has_lateral:
        warnings.warn(missing_lateral_message(tracks.source), MissingLateralWarning, stacklevel=2)
    warn_missing_lengths(tracks, stacklevel=3)
    if windows is None:
        windows = default_windows(tracks, window_s)
    q = frame_quantities(tracks, params, feature_set=feature_set)
    return aggregate(tracks, q, windows, feature_set=feature_set)


def vehicles_without_length(tracks: Tracks) -> tuple[int, int]:
    """(vehicles with no recorded length, all vehicles) of a site."""
    d = tracks.data
    length = d["length"].to_numpy()
    vid = d["vehicle_id"].to_numpy()
    n_vehicles = int(np.count_nonzero(vid[1:] != vid[:-1])) + 1  # rows sorted by vehicle
    if (length > 0).all():
        return 0, n_vehicles
    return int(len(np.unique(vid[length <= 0]))), n_vehicles


def warn_missing_lengths(tracks: Tracks, *, stacklevel: int = 2) -> None:
    """Issue :class:`MissingLengthWarning` when some vehicles of ``tracks`` have no length."""
    n_missing, n_all = vehicles_without_length(tracks)
    if n_missing:
        warnings.warn(
            missing_length_message(tracks.source, n_missing, n_all),
            MissingLengthWarning,
            stacklevel=stacklevel,
        )


def aggregate(
    tracks: Tracks,
    q: FrameQuantities,
    windows: pd.DataFrame,
    *,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> pd.DataFrame:
    """The feature table of ``windows`` from per-frame quantities (second pass, see module doc).

    Parameters
    ----------
    tracks : Tracks
        The site the quantities belong to (row for row).
    q : FrameQuantities
        From :func:`frame_quantities` (or assembled from partitions by :mod:`analysis.scale`),
        computed for ``feature_set`` (or a larger set).
    windows : DataFrame
        ``vehicle_id``, ``start_frame``, ``end_frame`` (inclusive).
    feature_set : {"paper", "extended"}, default "paper"
    """
    extended = _is_extended(feature_set)
    if extended and q.thw is None:
        raise InputError("the frame quantities were computed for the paper set, not 'extended'")
    w = _WindowSums.of(tracks, q, windows)
    lo, hi, n_frames = w.lo, w.hi, w.n_frames
    dt = 1.0 / tracks.fps
    v_front, n_front = w.mean_where(q.rel_front)
    v_back, n_back = w.mean_where(q.rel_back)
    v_left, n_left = w.mean_where(q.rel_left)
    v_right, n_right = w.mean_where(q.rel_right)
    s_front, _ = w.mean_where(q.gap_front)
    center = w.time_sum(np.nan_to_num(q.center_integrand, nan=0.0)) * dt
    center_ok = _segment_sum(np.isfinite(q.center_integrand).astype(np.float64), lo, hi)
    v_nei = w.time_sum(q.nei_rate) * dt
    s_center = np.where(center_ok == n_frames, center, np.nan)
    lane_changes = w.count(q.change)
    out = pd.DataFrame(
        {
            **_window_columns(tracks, windows, n_frames),
            "v_front": v_front,
            "v_back": v_back,
            "v_left": v_left,
            "v_right": v_right,
            "v_nei": v_nei,
            "v_avg": w.mean_all(q.speed),
            "s_front": s_front,
            "j_l": w.mean_all(q.abs_jy),
            "j_p": w.mean_all(q.abs_jx),
            "s_center": s_center,
        }
    )
    if extended:
        duration = w.time_sum(np.ones(len(w.frame))) * dt  # [s] the time the window's rows cover
        extra = _aggregate_extended(
            q,
            lo=lo,
            hi=hi,
            duration=duration,
            time_share=lambda mask: w.time_sum(mask.astype(np.float64)) * dt / duration,
            mean_where=w.mean_where,
            mean_all=w.mean_all,
            lane_changes=lane_changes,
            v_nei=v_nei,
            s_center=s_center,
        )
        for key in EXTENDED_KEYS:
            out[key] = extra[key]
    out["lane_changes"] = lane_changes
    out["n_front"] = n_front
    out["n_back"] = n_back
    out["n_left"] = n_left
    out["n_right"] = n_right
    out["n_nei"] = w.count(q.has_nei)
    out["lengths_missing"] = _segment_sum(q.no_length.astype(np.float64), lo, hi) > 0
    assert tuple(out.columns[7 : 7 + len(feature_keys(feature_set))]) == feature_keys(feature_set)
    return out


def _window_columns(
    tracks: Tracks, windows: pd.DataFrame, n_frames: np.ndarray
) -> dict[str, object]:
    """The identifying columns of the feature table: site, vehicle, frames, times [s]."""
    return {
        "location": tracks.location,
        "vehicle_id": windows["vehicle_id"].to_numpy(np.int64),
        "start_frame": windows["start_frame"].to_numpy(np.int64),
        "end_frame": windows["end_frame"].to_numpy(np.int64),
        "t_start": windows["start_frame"].to_numpy() / tracks.fps,
        "t_end": (windows["end_frame"].to_numpy() + 1) / tracks.fps,
        "n_frames": n_frames,
    }


@dataclass(frozen=True)
class _WindowSums:
    """Sums and means of per-row values over each window's rows ``[lo, hi)`` of a site."""

    tracks: Tracks
    span: np.ndarray | None
    frame: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_frames: np.ndarray
    w_start: np.ndarray
    w_end: np.ndarray

    @classmethod
    def of(cls, tracks: Tracks, q: FrameQuantities, windows: pd.DataFrame) -> _WindowSums:
        lo, hi = _window_rows(tracks, windows)
        return cls(
            tracks=tracks,
            span=q.span,
            frame=tracks.data["frame"].to_numpy(),
            lo=lo,
            hi=hi,
            n_frames=hi - lo,
            w_start=windows["start_frame"].to_numpy(np.int64),
            w_end=windows["end_frame"].to_numpy(np.int64),
        )

    def time_sum(self, values: np.ndarray) -> np.ndarray:
        """Σ value × frames it stands for, inside the window (× dt gives the integral)."""
        if self.span is None:
            return _segment_sum(values, self.lo, self.hi)
        return _span_sum(
            values, self.span, self.frame, self.lo, self.hi, self.w_start, self.w_end, self.tracks
        )

    def mean_where(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean over the frames where the value is finite, and the number of those frames."""
        ok = np.isfinite(values)
        total = _segment_sum(np.where(ok, values, 0.0), self.lo, self.hi)
        count = _segment_sum(ok.astype(np.float64), self.lo, self.hi)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, total / count, np.nan), count.astype(np.int64)

    def mean_all(self, values: np.ndarray) -> np.ndarray:
        """Mean that is NaN if any frame lacks the value (a missing jerk is not a zero jerk)."""
        m, count = self.mean_where(values)
        return np.where(count == self.n_frames, m, np.nan)

    def count(self, mask: np.ndarray) -> np.ndarray:
        """Rows of each window where ``mask`` holds."""
        return _segment_sum(mask.astype(np.float64), self.lo, self.hi).astype(np.int64)


def _aggregate_extended(
    q: FrameQuantities,
    *,
    lo: np.ndarray,
    hi: np.ndarray,
    duration: np.ndarray,
    time_share: Callable[[np.ndarray], np.ndarray],
    mean_where: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    mean_all: Callable[[np.ndarray], np.ndarray],
    lane_changes: np.ndarray,
    v_nei: np.ndarray,
    s_center: np.ndarray,
) -> dict[str, np.ndarray]:
    """The extended keys of each window (definitions in ``docs/trajectory_core.md``)."""
    assert q.thw is not None and q.ttc is not None and q.ax is not None and q.ay is not None
    assert q.brake_onset is not None and q.d_nei is not None and q.ttc2d is not None
    assert q.act is not None and q.drac is not None and q.brake_follower is not None
    minutes = duration / 60.0
    thw_mean, _ = mean_where(q.thw)
    mean_ax = mean_all(q.ax)
    spread = mean_all(q.ax * q.ax) - mean_ax * mean_ax
    onsets = _segment_sum(q.brake_onset.astype(np.float64), lo, hi)
    return {
        "thw_mean": thw_mean,
        "thw_min": _segment_min(q.thw, lo, hi),
        "thw_lt1": time_share(np.nan_to_num(q.thw, nan=np.inf) < THW_SHORT_S),
        "ttc_min": _segment_min(q.ttc, lo, hi),
        "tet3": time_share(np.nan_to_num(q.ttc, nan=np.inf) < TTC_CRITICAL_S),
        "acc_long_std": np.sqrt(np.maximum(spread, 0.0)),
        "hard_brake_rate": onsets / minutes,
        "lane_change_rate": lane_changes / minutes,
        "acc_lat_rms": np.sqrt(mean_all(q.ay * q.ay)),
        "v_nei_rate": v_nei / duration,
        "s_center_rate": s_center / duration,
        "s_front_min": _segment_min(q.gap_front, lo, hi),
        "d_nei_min": _segment_min(q.d_nei, lo, hi),
        "ttc2d_min": _segment_min(q.ttc2d, lo, hi),
        "tet2d3": time_share(np.nan_to_num(q.ttc2d, nan=np.inf) < TTC_CRITICAL_S),
        "act_min": _segment_min(q.act, lo, hi),
        "drac_max": -_segment_min(-q.drac, lo, hi),
        "brake_follower_rate": _segment_sum(q.brake_follower.astype(np.float64), lo, hi) / minutes,
    }


def _segment_min(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Smallest finite ``values[lo:hi]`` of every window; NaN where none is finite."""
    padded = np.append(np.where(np.isfinite(values), values, np.inf), np.inf)
    idx = np.column_stack((lo, hi)).ravel()
    mins = np.minimum.reduceat(padded, idx)[::2]
    return np.where((hi > lo) & np.isfinite(mins), mins, np.nan)


def _span_sum(
    values: np.ndarray,
    span: np.ndarray,
    frame: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    w_start: np.ndarray,
    w_end: np.ndarray,
    tracks: Tracks,
) -> np.ndarray:
    """Σ over the frames ``[w_start, w_end]`` of a piecewise-constant ``values``.

    Row i holds its value over frames ``[frame_i, frame_i + span_i)``; the sum counts only the
    part of each row's frames inside the window, including a row just before the window whose
    filled gap reaches into it.
    """
    total = _segment_sum(values * span, lo, hi)
    last = hi - 1
    overshoot = np.maximum(frame[last] + span[last] - (w_end + 1), 0)
    total = total - values[last] * overshoot
    vid = tracks.data["vehicle_id"].to_numpy()
    prev = np.maximum(lo - 1, 0)
    same = (lo > 0) & (vid[prev] == vid[lo])
    spill = np.minimum(frame[prev] + span[prev], w_end + 1) - w_start
    return total + np.where(same, values[prev] * np.maximum(spill, 0), 0.0)


def _window_rows(tracks: Tracks, windows: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Row range [lo, hi) of each window in ``tracks.data``; errors name the bad window."""
    missing = {"vehicle_id", "start_frame", "end_frame"} - set(windows.columns)
    if missing:
        raise InputError(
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
        raise InputError(f"window {i}: vehicle {w_vid[i]} is not in {tracks.source}")
    if (w_end < w_start).any():
        i = int(np.flatnonzero(w_end < w_start)[0])
        raise InputError(f"window {i}: end_frame {w_end[i]} is before start_frame {w_start[i]}")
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
        raise InputError(
            f"window {i}: vehicle {w_vid[i]} has no frames in [{w_start[i]}, {w_end[i]}]"
        )
    return lo, hi
