"""Which target windows become clips: candidate windows and a spread-out choice among them.

A **candidate window** is ``W`` seconds of one target that the clip can show whole: the target
is recorded at every track frame of the window plus the one after it (the last output frames
interpolate towards it), and its whole body (front bumper ``x`` to rear ``x - length``) stays
inside the visible section (:func:`renderer.road.visible_section`) all that time.

``--select diverse`` (paper §IV-A: a wide spread of behaviour, not the first N vehicles) is a
greedy stratified choice over *cells*: each stratification feature's candidate values are cut
into quantile bins (quintiles when N >= 5) and every (feature, bin) wants one pick; the named
strata of DESIGN §5 (:data:`STRATA`: lane changers, fast, slow, close followers, weavers) each
want their quota (lane changers a quarter of N, the others one). Each pick is the candidate
serving most still-wanted cells, ties broken by the largest distance (in per-feature rank space)
from the windows already picked, then by a seeded random order; once every cell is served the
remaining picks are farthest-point picks in that space. At most one window per target vehicle.
The result is deterministic for a seed, and :func:`spread_table` reports what was covered.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.errors import SelectionError
from analysis.tracks import Tracks
from renderer.road import RoadSection, display_sizes

__all__ = [
    "STRATA",
    "STRATIFY_KEYS",
    "Selection",
    "SelectionError",
    "Stratum",
    "candidate_windows",
    "default_bins",
    "quantile_bins",
    "select_diverse",
    "select_ids",
    "spread_table",
    "window_frames",
]

#: Features the diverse selection stratifies on (the paper's behaviour features).
STRATIFY_KEYS: tuple[str, ...] = ("v_nei", "s_center", "j_l", "v_avg", "s_front")


def window_frames(seconds: float, fps: float) -> int:
    """Number of track frames in a window of ``seconds`` [s] at ``fps`` [Hz]."""
    n = int(round(seconds * fps))
    if n < 2 or abs(n - seconds * fps) > 1e-6:
        raise SelectionError(
            f"`seconds` must be a whole number (>= 2) of track frames at {fps:g} Hz; got {seconds}"
        )
    return n


def candidate_windows(
    tracks: Tracks,
    road: RoadSection,
    *,
    seconds: float,
    stride_s: float,
) -> pd.DataFrame:
    """Every candidate window of every vehicle, starts at least ``stride_s`` apart per vehicle.

    Parameters
    ----------
    tracks : Tracks
        One site.
    road : RoadSection
        Gives the visible section.
    seconds : float
        Window length W [s]; a whole number of track frames.
    stride_s : float
        Minimum spacing of two windows of the same vehicle [s] (W: non-overlapping).

    Returns
    -------
    DataFrame with ``vehicle_id, start_frame, end_frame`` (inclusive), sorted.
    """
    n = window_frames(seconds, tracks.fps)
    stride = max(1, int(round(stride_s * tracks.fps)))
    d = tracks.data
    vid = d["vehicle_id"].to_numpy()
    frame = d["frame"].to_numpy()
    x = d["x"].to_numpy()
    length, _ = display_sizes(tracks)
    inside = (x - length >= road.x_start) & (x <= road.x_end)
    # Window starting at row i uses rows i .. i+n (n frames plus the one after).
    bad = np.r_[0, np.cumsum(~inside)]
    i = np.arange(len(d) - n)
    ok = (vid[i + n] == vid[i]) & (frame[i + n] - frame[i] == n) & (bad[i + n + 1] - bad[i] == 0)
    starts = i[ok]
    cand_vid, cand_frame = vid[starts], frame[starts]
    keep = _greedy_spacing(cand_vid, cand_frame, stride)
    return pd.DataFrame(
        {
            "vehicle_id": cand_vid[keep].astype(np.int64),
            "start_frame": cand_frame[keep].astype(np.int64),
            "end_frame": (cand_frame[keep] + n - 1).astype(np.int64),
        }
    )


def _greedy_spacing(vid: np.ndarray, frame: np.ndarray, stride: int) -> np.ndarray:
    """Boolean mask keeping, per vehicle in frame order, starts at least ``stride`` apart."""
    keep = np.zeros(len(vid), bool)
    if len(vid) == 0:
        return keep
    bounds = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1], True])
    # Greedy spacing is sequential within a vehicle; the loop is over vehicles and, inside,
    # over picks (a few per vehicle), each pick a vectorised search.
    for s, e in zip(bounds[:-1], bounds[1:], strict=True):
        f = frame[s:e]
        j = 0
        while j < len(f):
            keep[s + j] = True
            j = int(np.searchsorted(f, f[j] + stride, side="left"))
    return keep


def quantile_bins(values: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Quantile bin of every value and the bin edges.

    Returns
    -------
    bins : ndarray of int, shape (n,)
        ``0 .. n_bins-1``; ``-1`` where the value is NaN.
    edges : ndarray of shape (n_bins + 1,)
        The ``k / n_bins`` quantiles of the finite values (all NaN when none is finite).
        Bin ``b`` holds ``edges[b] <= v < edges[b+1]`` (the last bin includes its top edge).
    """
    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    if not finite.any():
        return np.full(len(values), -1), np.full(n_bins + 1, np.nan)
    edges = np.quantile(values[finite], np.linspace(0, 1, n_bins + 1))
    bins = np.searchsorted(edges[1:-1], values, side="right")
    return np.where(finite, bins, -1), edges


@dataclass(frozen=True)
class Stratum:
    """A named kind of driver the choice must include (DESIGN §5: lane changers, fast, slow,
    close followers, weavers).

    Parameters
    ----------
    name : str
    key : str
        Feature (or ``lane_changes``) it is defined on.
    quantile : float or None
        Members are at or above (``above`` True) / at or below this quantile of the candidates'
        finite values; None means ``key > 0`` (a count).
    above : bool
    share : float
        Wanted share of the ``n`` picks (at least one when the stratum has members).
    """

    name: str
    key: str
    quantile: float | None = None
    above: bool = True
    share: float = 0.0

    def members(self, candidates: pd.DataFrame) -> np.ndarray:
        if self.key not in candidates:
            return np.zeros(len(candidates), bool)
        v = candidates[self.key].to_numpy(dtype=np.float64)
        finite = np.isfinite(v)
        if self.quantile is None:
            return finite & (v > 0)
        if not finite.any():
            return np.zeros(len(v), bool)
        q = float(np.quantile(v[finite], self.quantile))
        return finite & ((v >= q) if self.above else (v <= q))

    def quota(self, n: int, candidates: pd.DataFrame) -> int:
        return int(self.members(candidates).any()) * max(1, int(round(self.share * n)))


#: The default strata; with quintile cells on STRATIFY_KEYS they make up the cells to cover.
STRATA: tuple[Stratum, ...] = (
    Stratum("lane changer", "lane_changes", None, share=0.25),
    Stratum("fast (v_avg >= p90)", "v_avg", 0.9, above=True),
    Stratum("slow (v_avg <= p10)", "v_avg", 0.1, above=False),
    Stratum("close follower (s_front <= p10)", "s_front", 0.1, above=False),
    Stratum("weaver (s_center >= p90)", "s_center", 0.9, above=True),
)


@dataclass(frozen=True)
class Selection:
    """The chosen windows (rows of the candidate table) and how they spread.

    Attributes
    ----------
    chosen : DataFrame
        Rows of the candidates, in pick order.
    spread : DataFrame
        :func:`spread_table` of the choice.
    """

    chosen: pd.DataFrame
    spread: pd.DataFrame


def _rank_space(features: pd.DataFrame, keys: Sequence[str]) -> np.ndarray:
    """Per-key percentile ranks in [0, 1]; NaN sits at 0.5 (no information either way)."""
    cols = []
    for k in keys:
        r = features[k].rank(pct=True).to_numpy(dtype=np.float64)
        cols.append(np.where(np.isfinite(r), r, 0.5))
    return np.column_stack(cols) if cols else np.zeros((len(features), 0))


def _cells(
    features: pd.DataFrame,
    keys: Sequence[str],
    n_bins: int,
    strata: Sequence[Stratum],
    n: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Cell membership (n_candidates, n_cells) and how many picks each cell wants."""
    columns, need = [], []
    for k in keys:
        bins, _ = quantile_bins(features[k].to_numpy(), n_bins)
        for b in range(n_bins):
            member = bins == b
            if member.any():
                columns.append(member)
                need.append(1)
    for st in strata:
        q = st.quota(n, features)
        if q:
            columns.append(st.members(features))
            need.append(q)
    matrix = np.column_stack(columns) if columns else np.zeros((len(features), 0), bool)
    return matrix, np.array(need, dtype=np.int64)


def default_bins(n: int) -> int:
    """Quantile bins per feature for a choice of ``n`` windows: quintiles, fewer when n < 5."""
    return max(1, min(5, n))


def select_diverse(
    candidates: pd.DataFrame,
    n: int,
    *,
    seed: int = 0,
    keys: Sequence[str] = STRATIFY_KEYS,
    strata: Sequence[Stratum] = STRATA,
    n_bins: int | None = None,
    vehicle_key: Sequence[str] = ("vehicle_id",),
) -> Selection:
    """Choose ``n`` candidate windows spread over the features (see the module docstring).

    Parameters
    ----------
    candidates : DataFrame
        One row per candidate window with the columns ``keys``, ``lane_changes`` and
        ``vehicle_key`` (as :func:`analysis.features.compute_features` returns them).
    n : int
        Windows to choose (fewer when there are fewer distinct vehicles).
    seed : int
        Seed of the tie-breaking order.
    keys : sequence of str
        Features whose quantile bins must each hold a pick.
    strata : sequence of Stratum
        Named kinds of driver, each wanting its quota of picks.
    n_bins : int, optional
        Quantile bins per feature; :func:`default_bins` of ``n`` by default.
    vehicle_key : sequence of str
        Columns identifying a vehicle (add a site column when candidates pool several sites).
    """
    if n < 1:
        raise SelectionError(f"`n` must be >= 1; got {n}")
    if len(candidates) == 0:
        raise SelectionError("no candidate windows to choose from")
    candidates = candidates.reset_index(drop=True)
    bins = n_bins or default_bins(n)
    cells, need = _cells(candidates, keys, bins, strata, n)
    space = _rank_space(candidates, keys)
    rng = np.random.default_rng(seed)
    tiebreak = rng.permutation(len(candidates)).astype(np.float64)
    vehicle = candidates.groupby(list(vehicle_key), sort=False).ngroup().to_numpy()

    available = np.ones(len(candidates), bool)
    nearest = np.full(len(candidates), np.inf)  # distance to the closest pick so far
    picks: list[int] = []
    # n picks, each a vectorised scoring of every candidate.
    while len(picks) < n and available.any():
        gain = cells[:, need > 0].sum(axis=1).astype(np.float64)
        gain[~available] = -1.0
        spread = np.where(np.isfinite(nearest), nearest, 0.0)
        # Lexicographic: gain first, then distance to the picks so far, then the seeded order.
        best = int(np.lexsort((tiebreak, spread, gain))[-1])
        picks.append(best)
        need = need - cells[best]
        available &= vehicle != vehicle[best]
        nearest = np.minimum(nearest, np.linalg.norm(space - space[best], axis=1))
    chosen = candidates.iloc[picks].reset_index(drop=True)
    table = spread_table(candidates, chosen, keys=keys, strata=strata, n_bins=bins, n=n)
    return Selection(chosen=chosen, spread=table)


def spread_table(
    candidates: pd.DataFrame,
    chosen: pd.DataFrame,
    *,
    keys: Sequence[str] = STRATIFY_KEYS,
    strata: Sequence[Stratum] = STRATA,
    n_bins: int = 5,
    n: int | None = None,
) -> pd.DataFrame:
    """How a choice spreads over the candidates, one row per key, then one per stratum.

    Key rows (``kind`` = "quantiles"): ``bins`` (quantile bins holding at least one candidate),
    ``covered`` (those holding a chosen window), and the candidates' and chosen windows'
    min/max. Stratum rows (``kind`` = "stratum"): ``bins`` = its quota for ``n`` picks (0 when
    no candidate belongs to it), ``covered`` = chosen members up to the quota, and
    ``n_candidates`` / ``n_chosen`` members.
    """
    n = len(chosen) if n is None else n
    rows = []
    for k in keys:
        cand = candidates[k].to_numpy(dtype=np.float64)
        ch = chosen[k].to_numpy(dtype=np.float64)
        cb, edges = quantile_bins(cand, n_bins)
        chb = (
            np.searchsorted(edges[1:-1], ch[np.isfinite(ch)], side="right")
            if np.isfinite(edges).all()
            else np.array([], int)
        )
        present = np.unique(cb[cb >= 0])
        rows.append(
            {
                "key": k,
                "kind": "quantiles",
                "bins": int(len(present)),
                "covered": int(len(np.intersect1d(np.unique(chb), present))),
                "cand_min": float(np.nanmin(cand)) if np.isfinite(cand).any() else np.nan,
                "cand_max": float(np.nanmax(cand)) if np.isfinite(cand).any() else np.nan,
                "chosen_min": float(np.nanmin(ch)) if np.isfinite(ch).any() else np.nan,
                "chosen_max": float(np.nanmax(ch)) if np.isfinite(ch).any() else np.nan,
                "n_candidates": int(np.isfinite(cand).sum()),
                "n_chosen": int(np.isfinite(ch).sum()),
            }
        )
    for st in strata:
        members = st.members(candidates)
        # Chosen rows are candidates: membership is judged with the candidates' thresholds.
        key = [c for c in ("site", "vehicle_id", "start_frame", "end_frame") if c in chosen]
        flagged = candidates.loc[members, key]
        n_chosen = len(chosen[key].merge(flagged, on=key)) if len(flagged) else 0
        quota = st.quota(n, candidates)
        rows.append(
            {
                "key": st.name,
                "kind": "stratum",
                "bins": quota,
                "covered": min(quota, n_chosen),
                "cand_min": np.nan,
                "cand_max": np.nan,
                "chosen_min": np.nan,
                "chosen_max": np.nan,
                "n_candidates": int(members.sum()),
                "n_chosen": int(n_chosen),
            }
        )
    return pd.DataFrame(rows)


def select_ids(
    candidates: pd.DataFrame, vehicle_ids: Sequence[int], *, source: str = "tracks"
) -> pd.DataFrame:
    """The earliest candidate window of each requested vehicle, in the order given.

    Raises
    ------
    SelectionError
        Naming the vehicles that have no candidate window.
    """
    first = candidates.sort_values(["vehicle_id", "start_frame"]).drop_duplicates("vehicle_id")
    by_id = first.set_index("vehicle_id")
    missing = [v for v in vehicle_ids if v not in by_id.index]
    if missing:
        raise SelectionError(
            f"{source}: vehicle(s) {missing} have no window that stays whole inside the "
            "recorded section for the clip length; choose others or shorten --seconds"
        )
    return by_id.loc[list(vehicle_ids)].reset_index()
