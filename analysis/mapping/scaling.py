"""Percentile scaling of trajectory features and the treatment of undefined (NaN) features.

Paper §IV-A scales every feature linearly with its 5th and 95th percentiles,
``(f - p5) / (p95 - p5)``, so a typical value lies in [0, 1]. Percentiles are taken over the
*rated clips* (each clip once, however many responses it has), so a clip rated often does not
weigh more in the scale than one rated once.

Undefined features. A feature is NaN when the neighbour it needs never appears in the window
(no leader: ``v_front`` and ``s_front``; no follower: ``v_back``; no car in the lane to the
left/right: ``v_left``/``v_right``). The treatment, applied identically when fitting and when
predicting, is:

* ``s_front`` NaN means "no leader in sight", i.e. the gap is as large as gaps get: it is
  imputed with the 95th percentile (scaled value 1.0). The extended set's gap-like features
  follow the same rule: ``thw_mean``, ``thw_min``, ``ttc_min``, ``s_front_min`` (no leader) and
  ``d_nei_min`` (no other vehicle at all) are "far" when undefined.
* every other NaN is imputed with the median of the rated clips (an uninformative value: the
  relative speed to a neighbour who is not there carries no evidence either way).

The imputation values are stored with the scaling (``fill``), so a prediction made later with
the fit's scaling treats NaN exactly as the fit did.

Transforms. Before the percentile scaling each feature passes through its transform
(:data:`analysis.keys.FEATURE_TRANSFORMS`, recorded per feature as ``transform``):

* ``linear``: the raw value;
* ``inverse``: ``1 / max(f, INVERSE_FLOOR_S)`` for times to collision and headways; NaN (no
  leader, no other car) is 0, the inverse of an infinite time, so it needs no imputation;
* ``log``: ``ln(max(f, LOG_FLOOR_M))`` for gaps and distances; NaN stays NaN and is imputed by
  the rule above (p95 of the logs: "far").

``p5``, ``p95`` and ``fill`` are then in the transformed unit (1/s, ln m). A scaling without a
``transform`` (every fit made before transforms existed, and ``paper-2018``) is linear.
Scaled values may be clipped to a range stated by the fit (:data:`SCALED_CLIP`), so one
extreme window cannot move a score without bound.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from analysis.keys import FEATURE_TRANSFORMS, RATE_KEYS, TRANSFORMS
from analysis.mapping.errors import MappingError

__all__ = [
    "FILL_P95_FEATURES",
    "INVERSE_FLOOR_S",
    "LOG_FLOOR_M",
    "RATE_MIN_WINDOW_S",
    "SCALED_CLIP",
    "FeatureScaling",
    "apply_scaling",
    "declared_transforms",
    "percentile_scaling",
    "shrink_rates",
    "transform_values",
]

#: Floor of an ``inverse`` feature [s]: a zero headway or TTC gives 1/0.1 s = 10 /s, not inf.
INVERSE_FLOOR_S = 0.1
#: Floor of a ``log`` feature [m]: touching or overlapping outlines give ln 0.1 m.
LOG_FLOOR_M = 0.1
#: Count rates from windows shorter than this [s] are shrunk toward the training median (the
#: clip length of the study, and the window the planner's scores are referred to).
RATE_MIN_WINDOW_S = 15.0
#: Range of scaled values in fits made with transforms: one p5-p95 span beyond either end.
SCALED_CLIP: tuple[float, float] = (-1.0, 2.0)

#: Features whose NaN means "as large as it gets" and is imputed with p95 (scaled 1.0).
FILL_P95_FEATURES: frozenset[str] = frozenset(
    {"s_front", "thw_mean", "thw_min", "ttc_min", "s_front_min", "d_nei_min"}
)


@dataclass(frozen=True)
class FeatureScaling:
    """Linear scaling of one feature, in the feature's own unit.

    Attributes
    ----------
    p5, p95 : float
        5th and 95th percentiles of the feature over the reference clips [feature unit].
    fill : float
        Raw value that replaces NaN before scaling [feature unit].
    fill_rule : str
        ``"p95"`` or ``"median"``: how ``fill`` was chosen.
    """

    p5: float
    p95: float
    fill: float
    fill_rule: str
    transform: str = "linear"

    def __post_init__(self) -> None:
        if self.transform not in TRANSFORMS:
            raise MappingError(
                f"transform must be one of {list(TRANSFORMS)}; got {self.transform!r}"
            )

    @property
    def span(self) -> float:
        """``p95 - p5`` [feature unit]."""
        return self.p95 - self.p5

    def to_dict(self) -> dict[str, float | str | None]:
        return {
            "p5": _num_or_none(self.p5),
            "p95": _num_or_none(self.p95),
            "fill": _num_or_none(self.fill),
            "fill_rule": self.fill_rule,
            "transform": self.transform,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object], *, feature: str) -> FeatureScaling:
        try:
            p5 = _none_to_nan(data["p5"])
            p95 = _none_to_nan(data["p95"])
        except KeyError as exc:
            raise MappingError(f"scaling of {feature!r} lacks {exc.args[0]!r}") from None
        rule = str(data.get("fill_rule", "p95" if feature in FILL_P95_FEATURES else "median"))
        fill = _none_to_nan(data.get("fill"))
        if np.isnan(fill):
            # Older payloads (or the bare §10 shape) carry only p5/p95: fall back to the rule.
            fill = p95 if rule == "p95" else 0.5 * (p5 + p95)
        transform = str(data.get("transform", "linear"))  # older fits: linear
        if transform not in TRANSFORMS:
            raise MappingError(
                f"scaling of {feature!r}: transform must be one of {list(TRANSFORMS)}; "
                f"got {transform!r}"
            )
        return cls(p5=p5, p95=p95, fill=fill, fill_rule=rule, transform=transform)


def declared_transforms(keys: Sequence[str]) -> dict[str, str]:
    """The declared transform of each key (:data:`analysis.keys.FEATURE_TRANSFORMS`)."""
    return {k: FEATURE_TRANSFORMS.get(k, "linear") for k in keys}


def transform_values(values: np.ndarray, transforms: Sequence[str]) -> np.ndarray:
    """Columns of raw ``values`` through their transforms (module docstring), shape kept."""
    x = np.array(values, dtype=float)
    for j, name in enumerate(transforms):
        if name == "inverse":
            col = x[:, j]
            x[:, j] = np.where(np.isnan(col), 0.0, 1.0 / np.maximum(col, INVERSE_FLOOR_S))
        elif name == "log":
            x[:, j] = np.log(np.maximum(x[:, j], LOG_FLOOR_M))  # NaN stays NaN
        elif name != "linear":
            raise MappingError(f"unknown transform {name!r}; expected one of {list(TRANSFORMS)}")
    return x


def shrink_rates(
    values: np.ndarray,
    keys: Sequence[str],
    duration_s: np.ndarray,
    scaling: dict[str, FeatureScaling],
    *,
    min_window_s: float = RATE_MIN_WINDOW_S,
) -> np.ndarray:
    """Count rates of windows shorter than ``min_window_s`` shrunk toward the training median.

    A rate ``r`` seen over ``T`` seconds becomes ``w·r + (1 - w)·m`` with ``w = min(1,
    T / min_window_s)`` and ``m`` the median of the fit's clips (its ``fill``): what one event
    in 2 s says is weighed as 2 s of evidence against a clip's worth. Columns not in
    :data:`analysis.keys.RATE_KEYS`, and windows of at least ``min_window_s``, are unchanged.

    Parameters
    ----------
    values : ndarray of shape (n, p)
        Raw features [feature units].
    keys : sequence of str, length p
    duration_s : ndarray of shape (n,)
        Each row's window [s].
    scaling : dict of str to FeatureScaling
        Gives each rate's median (``fill`` of a ``median``-rule feature).
    """
    x = np.array(values, dtype=float)
    t = np.asarray(duration_s, dtype=float)
    if t.shape != (x.shape[0],) or not (np.isfinite(t).all() and (t > 0).all()):
        raise MappingError(f"window durations must be {x.shape[0]} positive numbers [s]")
    w = np.minimum(1.0, t / min_window_s)
    for j, key in enumerate(keys):
        if key in RATE_KEYS and key in scaling:
            x[:, j] = w * x[:, j] + (1.0 - w) * scaling[key].fill
    return x


def percentile_scaling(
    values: np.ndarray,
    keys: Sequence[str],
    *,
    lower: float = 5.0,
    upper: float = 95.0,
    transforms: dict[str, str] | None = None,
) -> dict[str, FeatureScaling]:
    """Per-feature percentile scaling from a set of reference clips.

    Parameters
    ----------
    values : ndarray of shape (n_clips, n_features)
        Raw features, one row per clip (each clip once), NaN where undefined [feature units].
    keys : sequence of str, length n_features
        Feature keys naming the columns (``analysis.keys.FEATURE_KEYS`` order or any subset).
    lower, upper : float
        Percentiles [%] that map to 0 and 1.
    transforms : dict of str to str, optional
        Transform per key (missing keys: ``linear``); the percentiles are of the transformed
        values. Default: every key linear.

    Returns
    -------
    dict of str to FeatureScaling
        One entry per key. A feature with no defined value has NaN percentiles; a feature whose
        percentiles coincide has ``span == 0``. Both are legal here; :func:`apply_scaling` refuses
        them for features a model actually uses.
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 2 or x.shape[1] != len(keys):
        raise MappingError(f"values must have shape (n_clips, {len(keys)}); got {x.shape}")
    names = [(transforms or {}).get(k, "linear") for k in keys]
    x = transform_values(x, names)
    defined = ~np.isnan(x)
    has_any = defined.any(axis=0)
    # nanpercentile warns on all-NaN columns; compute those as NaN explicitly instead.
    safe = np.where(has_any[None, :], x, 0.0)
    p = np.full((3, x.shape[1]), np.nan)
    p[:, has_any] = np.nanpercentile(safe[:, has_any], [lower, 50.0, upper], axis=0)
    out: dict[str, FeatureScaling] = {}
    for j, key in enumerate(keys):
        rule = "p95" if key in FILL_P95_FEATURES else "median"
        fill = p[2, j] if rule == "p95" else p[1, j]
        out[key] = FeatureScaling(
            p5=p[0, j], p95=p[2, j], fill=fill, fill_rule=rule, transform=names[j]
        )
    return out


def apply_scaling(
    values: np.ndarray,
    keys: Sequence[str],
    scaling: dict[str, FeatureScaling],
    *,
    clip: tuple[float, float] | None = None,
) -> np.ndarray:
    """Transform, impute NaN and scale raw features with ``(f - p5) / (p95 - p5)``.

    Parameters
    ----------
    values : ndarray of shape (n_samples, n_features)
        Raw features [feature units], NaN where undefined.
    keys : sequence of str, length n_features
        Feature keys naming the columns; each must be in ``scaling``.
    scaling : dict of str to FeatureScaling
        Each key's transform, percentiles and fill value.
    clip : (low, high), optional
        Range the scaled values are clipped to; None: not clipped.

    Returns
    -------
    ndarray of shape (n_samples, n_features)
        Scaled features (dimensionless; 0 at p5, 1 at p95).

    Raises
    ------
    MappingError
        If a key has no scaling, undefined percentiles, or ``p95 == p5`` (a constant feature).
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 2 or x.shape[1] != len(keys):
        raise MappingError(f"values must have shape (n_samples, {len(keys)}); got {x.shape}")
    missing = [k for k in keys if k not in scaling]
    if missing:
        raise MappingError(f"no scaling for feature(s) {missing}")
    p5 = np.array([scaling[k].p5 for k in keys])
    span = np.array([scaling[k].span for k in keys])
    fill = np.array([scaling[k].fill for k in keys])
    undefined = [k for k, s in zip(keys, span, strict=True) if not np.isfinite(s)]
    if undefined:
        raise MappingError(f"feature(s) {undefined} are undefined (NaN) for every reference clip")
    constant = [k for k, s in zip(keys, span, strict=True) if s <= 0.0]
    if constant:
        raise MappingError(
            f"feature(s) {constant} are constant over the rated clips (p5 == p95), "
            "so they cannot be scaled or regressed on"
        )
    x = transform_values(x, [scaling[k].transform for k in keys])
    x = np.where(np.isnan(x), fill[None, :], x)
    scaled = (x - p5[None, :]) / span[None, :]
    if clip is not None:
        scaled = np.clip(scaled, clip[0], clip[1])
    return scaled


def _num_or_none(value: float) -> float | None:
    return None if not np.isfinite(value) else float(value)


def _none_to_nan(value: object) -> float:
    return float("nan") if value is None else float(value)  # type: ignore[arg-type]
