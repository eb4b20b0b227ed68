"""Identification by itself, before any planner: does the risk weight pick out risky drivers?

The closed loop's question (does identifying drivers make driving safer?) has a first half that
needs no planner: does the risk weight ``ρ = 1 / (1 + exp(S_TDBM))`` of a driver, computed from
what has been seen of it, separate the drivers of high-risk types from the others? This module
measures it as the area under the ROC curve (AUC: the chance that a high-risk driver gets a
higher ρ than another driver; 0.5 is chance, 1 perfect):

- **online**, as a function of how much history was observed: at evaluation times every
  ``every_s`` seconds, every vehicle seen over the whole last ``h`` seconds is scored from those
  ``h`` seconds alone, through the one scoring path of the planner and the closed loop
  (:func:`analysis.navigation.scores.scores_from_histories`, all vehicles of the window
  together, so leaders and followers are known), for each ``h`` of :data:`HISTORY_S`;
- **offline**, on whole clips: ρ from the clips' features through the fit (:func:`clip_auc`).

A fit never sees the labels: they come from the simulator's driver types and are used only to
score the ranking.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.navigation.costs import risk_weight
from analysis.navigation.scores import scores_from_histories
from analysis.tracks import Tracks

if TYPE_CHECKING:
    from analysis.mapping import Fit

__all__ = [
    "HISTORY_S",
    "auc",
    "auc_by_history",
    "auc_intervals",
    "clip_auc",
    "resampled_aucs",
    "risk_by_history",
]

#: History lengths the online AUC is reported at [s] (keys "1", "2", "5", "10", "15").
HISTORY_S: tuple[float, ...] = (1.0, 2.0, 5.0, 10.0, 15.0)


def auc(high_risk: np.ndarray, rho: np.ndarray) -> float | None:
    """Area under the ROC curve of ``rho`` for the labels (scikit-learn); None with one class."""
    from sklearn.metrics import roc_auc_score

    labels = np.asarray(high_risk, dtype=bool)
    if labels.all() or not labels.any():
        return None
    return float(roc_auc_score(labels, np.asarray(rho, dtype=float)))


def _windows(times: np.ndarray, h: float, every_s: float, step: float) -> np.ndarray:
    """Evaluation times ``T`` with a full ``h``-second window ``[T - h, T]`` in the record."""
    first, last = float(times.min()) + h, float(times.max())
    if first > last + 1e-9:
        return np.empty(0)
    return np.round(np.arange(first, last + step / 2, every_s) / step) * step


def risk_by_history(
    fit: Fit,
    tracks: Tracks,
    high_risk: Mapping[int, bool],
    *,
    lane_width: float,
    lanes: int,
    history_s: Sequence[float] = HISTORY_S,
    every_s: float = 5.0,
) -> pd.DataFrame:
    """Every vehicle's ρ from its last ``h`` seconds, at times every ``every_s`` seconds.

    Parameters
    ----------
    fit : analysis.mapping.Fit
    tracks : Tracks
        The traffic, canonical (road frame, front-bumper ``x``).
    high_risk : mapping of vehicle id to bool
        The label of each vehicle (its driver type is high-risk); vehicles not in it are left
        out.
    lane_width, lanes
        Road geometry [m], [-].
    history_s : sequence of float
        History lengths [s].
    every_s : float
        Spacing of the evaluation times [s].

    Returns
    -------
    DataFrame with ``vehicle_id``, ``t_s`` (end of the window), ``history_s``, ``s_tdbm``,
    ``rho`` and ``high_risk``, one row per vehicle seen over the whole window.
    """
    if not every_s > 0 or any(not h > 0 for h in history_s):
        raise InputError(f"every_s and history_s must be > 0; got {every_s}, {list(history_s)}")
    d = tracks.data
    d = d[d["vehicle_id"].isin(list(high_risk))]
    step = 1.0 / tracks.fps
    t = d["frame"].to_numpy() * step
    ids = d["vehicle_id"].to_numpy()
    cols = np.column_stack([t, d["x"], d["y"], d["speed"]])
    rows: list[dict[str, float | int | bool]] = []
    for h in history_s:
        for end in _windows(t, h, every_s, step) if len(t) else []:
            inside = (t >= end - h - step / 2) & (t <= end + step / 2)
            seen = _fully_seen(ids[inside], t[inside], end - h, end, step)
            if not seen:
                continue
            hist = [cols[inside][ids[inside] == v] for v in seen]
            size = d.loc[inside].groupby("vehicle_id")[["length", "width"]].first()
            scores = scores_from_histories(
                fit, hist, lane_width=lane_width, lanes=lanes,
                lengths=size.loc[seen, "length"].tolist(), widths=size.loc[seen, "width"].tolist(),
            )  # fmt: skip
            for v, sc in zip(seen, scores, strict=True):
                rows.append({
                    "vehicle_id": int(v), "t_s": float(end), "history_s": float(h),
                    "s_tdbm": float(sc.s_tdbm), "rho": float(risk_weight(sc.s_tdbm)),
                    "high_risk": bool(high_risk[int(v)]),
                })  # fmt: skip
    return pd.DataFrame(
        rows, columns=["vehicle_id", "t_s", "history_s", "s_tdbm", "rho", "high_risk"]
    )


def _fully_seen(ids: np.ndarray, t: np.ndarray, start: float, end: float, step: float) -> list[int]:
    """Vehicles present at both ends of ``[start, end]`` (to half a step)."""
    frame = pd.DataFrame({"v": ids, "t": t}).groupby("v")["t"].agg(["min", "max"])
    ok = (frame["min"] <= start + step / 2) & (frame["max"] >= end - step / 2)
    return [int(v) for v in frame.index[ok]]


def auc_by_history(table: pd.DataFrame) -> dict[str, float | None]:
    """The AUC of ρ at each history length of a :func:`risk_by_history` table (keys ``"5"``:
    seconds, as ``%g``), pooled over vehicles and times."""
    out: dict[str, float | None] = {}
    for h, g in table.groupby("history_s", sort=True):
        out[f"{float(h):g}"] = auc(g["high_risk"].to_numpy(), g["rho"].to_numpy())
    return out


def auc_intervals(
    table: pd.DataFrame,
    *,
    cluster: str = "seed",
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, dict[str, float | int | None]]:
    r""":func:`auc_by_history` with percentile intervals from resampling whole ``cluster``\ s
    (episodes: the rows of one episode share its traffic), per history length.

    Returns ``{"5": {"auc": .., "low": .., "high": .., "n_rows": .., "n_clusters": ..}}``.
    """
    rng = np.random.default_rng(seed)
    out: dict[str, dict[str, float | int | None]] = {}
    alpha = (1.0 - level) / 2.0
    for h, g in table.groupby("history_s", sort=True):
        labels, rho = g["high_risk"].to_numpy(dtype=bool), g["rho"].to_numpy(dtype=float)
        groups, inverse = np.unique(g[cluster].to_numpy(), return_inverse=True)
        k = len(groups)
        picks = rng.integers(k, size=(n_boot, k))
        counts = np.zeros((n_boot, k))
        np.add.at(counts, (np.repeat(np.arange(n_boot), k), picks.ravel()), 1.0)
        values = np.concatenate([
            resampled_aucs(labels, rho, inverse, counts[b : b + 256])
            for b in range(0, n_boot, 256)
        ])  # fmt: skip
        draws = values[np.isfinite(values)]
        low, high = np.quantile(draws, [alpha, 1.0 - alpha]) if draws.size else (None, None)
        out[f"{float(h):g}"] = {
            "auc": auc(labels, rho),
            "low": None if low is None else float(low),
            "high": None if high is None else float(high),
            "n_rows": int(len(g)),
            "n_clusters": int(len(groups)),
        }
    return out


def resampled_aucs(
    labels: np.ndarray, rho: np.ndarray, cluster: np.ndarray, counts: np.ndarray
) -> np.ndarray:
    """The AUC of every resample at once: resample ``b`` takes cluster ``c`` ``counts[b, c]``
    times (rows of ``cluster`` index ``c``). The Mann-Whitney count with ties as halves, over
    the distinct values of ``rho``, so each resample is two matrix products and a cumulative
    sum rather than a sort; NaN where a resample has one class only.
    """
    levels, level_of = np.unique(rho, return_inverse=True)
    shape = (counts.shape[1], len(levels))
    pos, neg = np.zeros(shape), np.zeros(shape)
    np.add.at(pos, (cluster[labels], level_of[labels]), 1.0)
    np.add.at(neg, (cluster[~labels], level_of[~labels]), 1.0)
    w_pos, w_neg = counts @ pos, counts @ neg  # (B, levels): weight of each value
    below = np.cumsum(w_neg, axis=1) - w_neg  # negatives strictly below each value
    pairs = w_pos.sum(axis=1) * w_neg.sum(axis=1)
    wins = (w_pos * (below + 0.5 * w_neg)).sum(axis=1)
    return np.where(pairs > 0, wins / np.where(pairs > 0, pairs, 1.0), np.nan)


def clip_auc(fit: Fit, features: pd.DataFrame, high_risk: Sequence[bool]) -> float | None:
    """The AUC of ρ predicted from whole clips' raw ``features`` (one row per clip's target)."""
    from analysis.mapping import predict

    s = predict(fit, features).s_tdbm
    return auc(np.asarray(high_risk, dtype=bool), risk_weight(np.asarray(s, dtype=float)))
