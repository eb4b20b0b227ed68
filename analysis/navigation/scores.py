"""Neighbour scores (S_TDBM and the four attentions) given directly, from features, or from
recent histories run through the trajectory core and a mapping fit (DESIGN §7).

:func:`scores_from_histories` is the one scoring path from histories: the planner endpoint
and the closed loop both call it, so the same histories give the same scores by both. It puts
the neighbours' and the ego's histories on one clock (a neighbour following the ego has the
ego as its leader), computes the features of the fit's feature set, rescales the integral
features to the model's reference window, and applies the fit; each score names the features
it had to impute.

The fit is an :class:`analysis.mapping.Fit` passed in by the caller (the built-in
``paper_2018()``, or a stored fit the app loaded); this module never reads the database.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from analysis.errors import MappingError, ScoreError, TrackDataError
from analysis.keys import ATTENTION_KEYS, FEATURE_SETS
from analysis.road import DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH, Road

if TYPE_CHECKING:  # the mapping package is imported only by the paths that score
    from analysis.mapping.record import Fit

__all__ = [
    "INTEGRAL_FEATURES",
    "REFERENCE_WINDOW_S",
    "NeighborScores",
    "ScoreError",
    "histories_to_tracks",
    "scores_from_features",
    "scores_from_histories",
]


#: Features defined as time integrals over the window (DESIGN §4): they scale with its length.
#: (The extended set's rates and shares do not, which is why it has them.)
INTEGRAL_FEATURES: tuple[str, ...] = ("v_nei", "s_center")

#: The window the models' scaling describes [s]: ``paper-2018`` is scaled on 15-s windows of
#: the sample traffic (the clip length), and fits on clips of that length. Integral features
#: of a history of another length are rescaled to it.
REFERENCE_WINDOW_S = 15.0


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
    imputed : tuple of str
        Features the model needed but the neighbour's features or history left undefined,
        replaced by the fit's fill values (empty when none, and for given scores).
    """

    s_tdbm: float
    attention: tuple[float, float, float, float]
    source: str = "scores"
    imputed: tuple[str, ...] = ()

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


def _predict(
    fit: Fit, features: pd.DataFrame, duration_s: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray, tuple[tuple[str, ...], ...]]:
    # Imported here: only the features/history paths need the mapping package.
    from analysis.mapping import predict

    pred = predict(fit, features, duration_s=duration_s)
    s = np.asarray(pred.s_tdbm, dtype=np.float64).reshape(-1)
    att = pred.attention.loc[:, list(ATTENTION_KEYS)].to_numpy(dtype=np.float64)
    return s, att, pred.imputed


def scores_from_features(
    fit: Fit,
    features: Sequence[Mapping[str, float | None]],
    *,
    source: str = "features",
    duration_s: Sequence[float] | None = None,
) -> list[NeighborScores]:
    """Scores of several neighbours from their raw (unscaled) feature values.

    Parameters
    ----------
    fit : analysis.mapping.Fit
        The model (``paper_2018()`` or a stored fit).
    features : sequence of mapping
        One mapping per neighbour with (some of) the keys of the fit's feature set (keys of
        the extended set a paper-set model does not use are ignored); None = unknown (NaN,
        which the mapping's own missing-value rule handles, and the score names).
    duration_s : sequence of float, optional
        The window each neighbour's features describe [s]: a fit that states a minimum window
        for its count rates shrinks those of shorter windows toward its median
        (:func:`analysis.mapping.scaling.shrink_rates`). None: taken as long enough.

    Raises
    ------
    ScoreError
        If a key is unknown or the model cannot give finite scores for a neighbour.
    """
    if not features:
        return []
    known = FEATURE_SETS["extended"]
    keys = fit.feature_keys
    for i, f in enumerate(features):
        unknown = sorted(set(f) - set(known))
        if unknown:
            raise ScoreError(f"features[{i}] has unknown key(s) {unknown}; expected {known}")
    table = pd.DataFrame(
        [{k: (np.nan if f.get(k) is None else float(f[k])) for k in keys} for f in features]  # type: ignore[arg-type]
    )
    try:
        s, att, imputed = _predict(fit, table, duration_s)
    except MappingError as exc:  # a fit that cannot be applied to these features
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
            imputed=imputed[i],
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
    road = Road(lanes=lanes, lane_width=lane_width)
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
                    "lane": road.lane_of(h[:, 2]),
                    "length": DEFAULT_VEHICLE_LENGTH if lengths is None else float(lengths[i]),
                    "width": DEFAULT_VEHICLE_WIDTH if widths is None else float(widths[i]),
                    "preceding": 0,
                    "following": 0,
                }
            )
        )
    try:
        return from_frame(pd.concat(parts, ignore_index=True), fps=fps, source="planner history")
    except TrackDataError as exc:  # say it in the planner's terms
        raise ScoreError(f"histories are not valid tracks: {exc}") from None


def scores_from_histories(
    fit: Fit,
    neighbors: Sequence[np.ndarray],
    *,
    ego: np.ndarray | None = None,
    lane_width: float,
    lanes: int,
    lengths: Sequence[float] | None = None,
    widths: Sequence[float] | None = None,
    ego_length: float = DEFAULT_VEHICLE_LENGTH,
    ego_width: float = DEFAULT_VEHICLE_WIDTH,
    reference_window_s: float | None = REFERENCE_WINDOW_S,
    feature_params: Any = None,
) -> list[NeighborScores]:
    """Scores of each neighbour from its recent history, seen with the ego's own track.

    The one path from histories to scores (the planner endpoint and the closed loop call it).

    Parameters
    ----------
    fit : analysis.mapping.Fit
        The model; its ``feature_set`` decides which features are computed.
    neighbors : sequence of ndarray of shape (n_i, 4)
        Each neighbour's rows ``[t s, x m, y m, speed m/s]``: ``x`` the front bumper along the
        road (as in the canonical table), ``y`` the centre from the left road edge; all on one
        clock.
    ego : ndarray of shape (n, 4), optional
        The ego's own history in the same layout. It joins the neighbours' tracks, so a
        neighbour following the ego has the ego as its leader (and the ego counts in every
        neighbour's ``v_nei``); it is not scored itself.
    lane_width, lanes
        Road geometry [m], [-] (lane ids from ``y``).
    lengths, widths : sequence of float, optional
        The neighbours' sizes [m] (default :data:`analysis.road.DEFAULT_VEHICLE_LENGTH` ×
        :data:`~analysis.road.DEFAULT_VEHICLE_WIDTH`).
    ego_length, ego_width : float
        The ego's size [m].
    reference_window_s : float or None, default 15
        The window the model's scaling describes [s]: each neighbour's integral features
        (``v_nei``, ``s_center``, DESIGN §4), which grow with the window, are rescaled by
        ``reference_window_s / (its history's duration)``, so a car seen for 5 s is judged
        like one seen for a whole clip. None: no rescaling.
    feature_params : analysis.features.FeatureParams, optional

    Returns
    -------
    list of NeighborScores
        One per neighbour, in order, ``source="history"``, naming the features it imputed.
    """
    histories = [np.asarray(h, dtype=np.float64) for h in neighbors]
    if not histories:
        return []
    sizes_l = list(lengths) if lengths is not None else [DEFAULT_VEHICLE_LENGTH] * len(histories)
    sizes_w = list(widths) if widths is not None else [DEFAULT_VEHICLE_WIDTH] * len(histories)
    if ego is not None:
        histories.append(np.asarray(ego, dtype=np.float64))
        sizes_l.append(ego_length)
        sizes_w.append(ego_width)
    tracks = histories_to_tracks(
        histories, lane_width=lane_width, lanes=lanes, lengths=sizes_l, widths=sizes_w
    )
    feats = _history_features(tracks, fit, feature_params)
    feats = feats.sort_values("vehicle_id").reset_index(drop=True).iloc[: len(neighbors)]
    if len(feats) != len(neighbors):
        raise ScoreError(f"features came back for {len(feats)} of {len(neighbors)} histories")
    duration = (feats["t_end"] - feats["t_start"]).to_numpy()
    if reference_window_s is not None:
        for key in INTEGRAL_FEATURES:
            feats[key] = feats[key].to_numpy() * (reference_window_s / duration)
    keys = [k for k in fit.feature_keys if k in feats]
    rows = [
        {k: (None if pd.isna(v) else float(v)) for k, v in row.items()}
        for row in feats.loc[:, keys].to_dict("records")
    ]
    return scores_from_features(fit, rows, source="history", duration_s=duration.tolist())


def _history_features(tracks: Any, fit: Fit, feature_params: Any) -> pd.DataFrame:
    """The features of the fit's set for every vehicle of ``tracks`` (one row each).

    Raises
    ------
    ScoreError
        When the tracks' features cannot be computed (a malformed history).
    """
    from analysis.features import (
        FeatureParams,
        MissingLateralWarning,
        MissingLengthWarning,
        compute_features,
    )

    with warnings.catch_warnings():
        # Histories that never move sideways give NaN lateral features by design; the
        # mapping's missing-value rule handles them and the scores name them as imputed.
        warnings.simplefilter("ignore", MissingLateralWarning)
        warnings.simplefilter("ignore", MissingLengthWarning)
        try:
            feats: pd.DataFrame = compute_features(
                tracks,
                params=feature_params or FeatureParams(),
                feature_set=fit.feature_set,
            )
        except TrackDataError as exc:  # a bad history; any other error propagates as it is
            raise ScoreError(f"features of the histories failed: {exc}") from None
    return feats
