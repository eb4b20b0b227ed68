"""Neighbour scores (S_TDBM and the four attentions) given directly, from features, or from a
recent history run through the trajectory core and a mapping fit (DESIGN §7).

The fit is an :class:`analysis.mapping.Fit` passed in by the caller (the built-in
``paper_2018()``, or a stored fit the app loaded); this module never reads the database.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from analysis.keys import ATTENTION_KEYS, FEATURE_KEYS
from analysis.tracks import lane_of

__all__ = [
    "NeighborScores",
    "ScoreError",
    "histories_to_tracks",
    "scores_from_features",
    "scores_from_history",
]


#: Features defined as time integrals over the window (DESIGN §4): they scale with its length.
INTEGRAL_FEATURES: tuple[str, ...] = ("v_nei", "s_center")


class ScoreError(ValueError):
    """Raised when scores cannot be computed from what was given (the message says which)."""


@dataclass(frozen=True)
class NeighborScores:
    """TDBM scores of one neighbour.

    Attributes
    ----------
    s_tdbm : float
        Safety score (PC1, high = safe; paper eq. 8).
    attention : tuple of float
        ``following, preceding, adjacent, far`` on the −2…2 scale (paper eq. 7).
    source : str
        ``"scores"``, ``"features"`` or ``"history"``.
    """

    s_tdbm: float
    attention: tuple[float, float, float, float]
    source: str = "scores"

    def __post_init__(self) -> None:
        values = (self.s_tdbm, *self.attention)
        # math.isfinite on five floats: this runs once per neighbour per request
        if len(self.attention) != len(ATTENTION_KEYS) or not all(map(math.isfinite, values)):
            raise ScoreError(
                f"scores must be 1 + {len(ATTENTION_KEYS)} finite numbers; got {values}"
            )

    @classmethod
    def from_mapping(cls, scores: Mapping[str, float], source: str = "scores") -> NeighborScores:
        """From ``{"s_tdbm": …, "following": …, "preceding": …, "adjacent": …, "far": …}``."""
        missing = [k for k in ("s_tdbm", *ATTENTION_KEYS) if k not in scores]
        if missing:
            raise ScoreError(f"scores lack {missing}")
        return cls(
            s_tdbm=float(scores["s_tdbm"]),
            attention=tuple(float(scores[k]) for k in ATTENTION_KEYS),  # type: ignore[arg-type]
            source=source,
        )


def _predict(fit: Any, features: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    # Imported here: the mapping package is a sibling being built in parallel, and only the
    # features/history paths need it.
    from analysis.mapping import predict

    pred = predict(fit, features)
    s = np.asarray(pred.s_tdbm, dtype=np.float64).reshape(-1)
    att = pred.attention.loc[:, list(ATTENTION_KEYS)].to_numpy(dtype=np.float64)
    return s, att


def scores_from_features(
    fit: Any, features: Sequence[Mapping[str, float | None]], *, source: str = "features"
) -> list[NeighborScores]:
    """Scores of several neighbours from their raw (unscaled) feature values.

    Parameters
    ----------
    fit : analysis.mapping.Fit
        The model (``paper_2018()`` or a stored fit).
    features : sequence of mapping
        One mapping per neighbour with (some of) :data:`FEATURE_KEYS`; None = unknown (NaN,
        which the mapping's own missing-value rule handles).

    Raises
    ------
    ScoreError
        If a key is unknown or the model cannot give finite scores for a neighbour.
    """
    if not features:
        return []
    for i, f in enumerate(features):
        unknown = sorted(set(f) - set(FEATURE_KEYS))
        if unknown:
            raise ScoreError(f"features[{i}] has unknown key(s) {unknown}; expected {FEATURE_KEYS}")
    table = pd.DataFrame(
        [{k: (np.nan if f.get(k) is None else float(f[k])) for k in FEATURE_KEYS} for f in features]  # type: ignore[arg-type]
    )
    try:
        s, att = _predict(fit, table)
    except ValueError as exc:  # MappingError: a fit that cannot be applied to these features
        raise ScoreError(f"the model cannot score these features: {exc}") from None
    bad = ~(np.isfinite(s) & np.isfinite(att).all(axis=1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ScoreError(
            f"neighbour {i}: the model gave no finite score from features "
            f"{table.iloc[i].to_dict()} (a feature the model needs is missing)"
        )
    return [
        NeighborScores(
            s_tdbm=float(s[i]),
            attention=tuple(float(a) for a in att[i]),  # type: ignore[arg-type]
            source=source,
        )
        for i in range(len(s))
    ]


def histories_to_tracks(
    histories: Sequence[np.ndarray],
    *,
    lane_width: float,
    lanes: int,
    lengths: Sequence[float] | None = None,
    widths: Sequence[float] | None = None,
    fps: float | None = None,
) -> Any:
    """One canonical :class:`analysis.tracks.Tracks` from per-neighbour ``[t, x, y, speed]`` rows.

    Vehicle ``i`` of the result is ``histories[i]``; times [s] become frames at ``fps`` (the
    median sampling rate of the histories when None). All histories share one clock, so the
    neighbours see each other as leaders/followers when the features are computed.
    ``x`` is taken as the front bumper, as in the canonical table.
    """
    from analysis.tracks import from_frame

    histories = [np.asarray(h, dtype=np.float64) for h in histories]
    for i, h in enumerate(histories):
        if h.ndim != 2 or h.shape[1] != 4 or len(h) == 0:
            raise ScoreError(f"history of neighbour {i} must be rows of [t, x, y, speed]")
    if fps is None:
        steps = [np.diff(h[:, 0]) for h in histories if len(h) > 1]
        step = float(np.median(np.concatenate(steps))) if steps else 0.1
        if not step > 0:
            raise ScoreError("history times must increase")
        fps = 1.0 / step
    parts = []
    for i, h in enumerate(histories):  # one small table per neighbour, not a hot path
        frames = np.round(h[:, 0] * fps).astype(np.int64)
        if (np.diff(frames) <= 0).any():
            raise ScoreError(f"history of neighbour {i}: times must increase by ≥ 1/{fps:.3g} s")
        parts.append(
            pd.DataFrame(
                {
                    "vehicle_id": i + 1,
                    "frame": frames,
                    "x": h[:, 1],
                    "y": h[:, 2],
                    "speed": h[:, 3],
                    "accel": 0.0,
                    "lane": lane_of(h[:, 2], lane_width, lanes),
                    "length": 4.8 if lengths is None else float(lengths[i]),
                    "width": 1.9 if widths is None else float(widths[i]),
                    "preceding": 0,
                    "following": 0,
                }
            )
        )
    try:
        return from_frame(pd.concat(parts, ignore_index=True), fps=fps, source="planner history")
    except ValueError as exc:  # TrackDataError: say it in the planner's terms
        raise ScoreError(f"histories are not valid tracks: {exc}") from None


def scores_from_history(
    fit: Any,
    histories: Sequence[np.ndarray],
    *,
    lane_width: float,
    lanes: int,
    lengths: Sequence[float] | None = None,
    widths: Sequence[float] | None = None,
    feature_params: Any = None,
    reference_window_s: float | None = None,
) -> list[NeighborScores]:
    """Scores of each neighbour from its recent ``[t, x, y, speed]`` history.

    The histories go through :func:`analysis.features.compute_features` (each neighbour's whole
    history is its window) and then :func:`analysis.mapping.predict`. Histories too short for a
    feature leave it NaN, which the mapping treats by its own rule.

    ``reference_window_s`` [s]: the two integral features (``v_nei``, ``s_center``, DESIGN §4)
    grow with the window, and the mapping was fitted on clips of one length; when given, each
    neighbour's integrals are rescaled by ``reference_window_s / its history length`` so a
    vehicle seen for 5 s is judged like one seen for a whole clip (None: no rescaling).
    """
    from analysis.features import FeatureParams, MissingLateralWarning, compute_features

    tracks = histories_to_tracks(
        histories, lane_width=lane_width, lanes=lanes, lengths=lengths, widths=widths
    )
    with warnings.catch_warnings():
        # Histories that never move sideways (e.g. one neighbour keeping its lane perfectly)
        # give NaN lateral features by design; the mapping's missing-value rule handles them.
        warnings.simplefilter("ignore", MissingLateralWarning)
        try:
            feats = compute_features(tracks, params=feature_params or FeatureParams())
        except ValueError as exc:  # TrackDataError and parameter errors of the trajectory core
            raise ScoreError(f"features of the histories failed: {exc}") from None
    feats = feats.sort_values("vehicle_id").reset_index(drop=True)
    if len(feats) != len(histories):
        raise ScoreError(f"features came back for {len(feats)} of {len(histories)} histories")
    if reference_window_s is not None:
        span = np.array([max(h[-1, 0] - h[0, 0], 1e-3) for h in map(np.asarray, histories)])
        for key in INTEGRAL_FEATURES:
            feats[key] = feats[key].to_numpy() * (reference_window_s / span)
    rows = [
        {k: (None if pd.isna(v) else float(v)) for k, v in row.items()}
        for row in feats.loc[:, list(FEATURE_KEYS)].to_dict("records")
    ]
    return scores_from_features(fit, rows, source="history")
