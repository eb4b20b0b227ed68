"""Grouped cross-validation of rating models: every step refitted inside every fold.

The outer folds (:func:`outer_folds`) hold out whole groups (scenarios sharing a physical
vehicle, :mod:`analysis.validation.groups`). Inside each fold, from the training scenarios
only:

1. **scaling and imputation**: the mapping's own percentile scaling ``(f - p5)/(p95 - p5)``
   and NaN rule (:mod:`analysis.mapping.scaling`: p95 for gap-like features, else the
   median); features undefined or constant in the training fold are dropped;
2. **Lasso selection**: ``LassoCV`` on the scaled training features, its penalty chosen by an
   inner grouped cross-validation of the training groups; the features with non-zero weight
   at that penalty are selected (none: the model is the training mean);
3. **OLS** on the selected features, weighted by each scenario's number of raters (the variance
   of a mean rating is inversely proportional to it), then applied to the held-out fold.

Single-predictor models (the baselines and the zero-shot score) are calibrated by a weighted
OLS line per fold in the same way, so every model's out-of-fold predictions are on the rating
scale. :func:`cluster_bootstrap` resamples whole groups for intervals of r and of paired
differences of r.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.mapping.record import METHODS
from analysis.mapping.scaling import (
    SCALED_CLIP,
    apply_scaling,
    declared_transforms,
    percentile_scaling,
)

__all__ = [
    "FoldFit",
    "cluster_bootstrap",
    "lasso_ols_oof",
    "linear_oof",
    "metrics",
    "ols_oof",
    "outer_folds",
    "rule_key",
]


def outer_folds(groups: np.ndarray, n_splits: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, test) row indices of a grouped K-fold: no group is on both sides."""
    from sklearn.model_selection import GroupKFold

    n_groups = len(np.unique(groups))
    k = min(n_splits, n_groups)
    if k < 2:
        raise InputError(f"cross-validation needs at least 2 groups; got {n_groups}")
    x = np.zeros((len(groups), 1))
    return [(tr, te) for tr, te in GroupKFold(n_splits=k).split(x, groups=groups)]


@dataclass(frozen=True)
class FoldFit:
    """What one fold of :func:`lasso_ols_oof` chose."""

    selected: tuple[str, ...]
    alpha: float
    coef: tuple[float, ...]
    intercept: float


def _wls(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted least squares with intercept: [slopes..., intercept]."""
    design = np.column_stack((x, np.ones(len(y))))
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)
    return coef


def lasso_ols_oof(
    features: pd.DataFrame,
    y: np.ndarray,
    weights: np.ndarray,
    groups: np.ndarray,
    folds: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    inner_splits: int = 5,
    seed: int = 0,
    method: str = "lasso_ols",
    transformed: bool = False,
) -> tuple[np.ndarray, list[FoldFit]]:
    """Out-of-fold predictions of Lasso selection + OLS (or ridge, or elastic net), everything
    refitted per fold.

    Parameters
    ----------
    features : DataFrame of shape (n, p)
        Raw features (NaN where undefined), named so the mapping's NaN rule applies (a column
        ``ego_s_front`` follows the rule of ``s_front``).
    y : ndarray of shape (n,)
        Target.
    weights : ndarray of shape (n,)
        Weights of the OLS and Lasso fits.
    groups : ndarray of shape (n,)
        Group of each row (inner folds split by group too).
    folds : sequence of (train, test) index arrays
    method : {"lasso_ols", "ridge", "elastic_net"}
        ``lasso_ols``: the selection then OLS above. ``ridge`` / ``elastic_net``: all usable
        features, the penalty (and the elastic net's mixing ratio) chosen by the same inner
        grouped cross-validation, no refit (the penalised fit is the model).
    transformed : bool
        Apply each feature's declared transform before the scaling and clip the scaled values
        to :data:`~analysis.mapping.scaling.SCALED_CLIP` (:mod:`analysis.mapping.scaling`);
        False: linear and unclipped, as the mapping scaled before transforms existed.
    """
    keys = list(features.columns)
    raw = features.to_numpy(float)
    pred = np.full(len(y), np.nan)
    fits = []
    for train, test in folds:
        usable, x_train, x_test = _scaled(raw[train], raw[test], keys, transformed=transformed)
        names = [keys[j] for j in usable]
        w, yt = weights[train], y[train]
        inner = outer_folds(groups[train], inner_splits) if x_train.shape[1] else []
        fold = _Fold(x_train, x_test, yt, w, inner, names)
        if method != "lasso_ols" and x_train.shape[1]:
            pred[test], fold_fit = _penalised_fold(method, fold)
        else:
            pred[test], fold_fit = _lasso_ols_fold(fold, seed)
        fits.append(fold_fit)
    return pred, fits


@dataclass(frozen=True)
class _Fold:
    """One outer fold: scaled training and held-out features, the training target and
    weights, the inner folds (none without features) and the usable features' names."""

    x_train: np.ndarray
    x_test: np.ndarray
    y: np.ndarray
    w: np.ndarray
    inner: list[tuple[np.ndarray, np.ndarray]]
    names: list[str]


def _penalised_fold(method: str, fold: _Fold) -> tuple[np.ndarray, FoldFit]:
    """One fold of ridge or elastic net: the held-out predictions and the fit."""
    fit = _penalised(method, fold.x_train, fold.y, fold.w, fold.inner)
    return fit.predict(fold.x_test), FoldFit(
        selected=tuple(n for n, c in zip(fold.names, fit.coef_, strict=True) if c != 0),
        alpha=float(fit.alpha_),
        coef=tuple(float(c) for c in fit.coef_),
        intercept=float(fit.intercept_),
    )


def _lasso_ols_fold(fold: _Fold, seed: int) -> tuple[np.ndarray | float, FoldFit]:
    """One fold of Lasso selection + weighted OLS (no usable or no selected feature: the
    training mean): the held-out predictions and the fit."""
    from sklearn.linear_model import LassoCV

    x_train, x_test, y, w, names = fold.x_train, fold.x_test, fold.y, fold.w, fold.names

    selected: list[int] = []
    alpha = float("nan")
    if x_train.shape[1]:
        model = LassoCV(cv=fold.inner, max_iter=100_000, random_state=seed)
        model.fit(x_train, y, sample_weight=w)
        alpha = float(model.alpha_)
        selected = [k for k, c in enumerate(model.coef_) if abs(c) > 0]
    pred: np.ndarray | float
    if selected:
        coef = _wls(x_train[:, selected], y, w)
        pred = x_test[:, selected] @ coef[:-1] + coef[-1]
    else:
        coef = np.array([np.average(y, weights=w)])
        pred = coef[0]
    return pred, FoldFit(
        selected=tuple(names[k] for k in selected),
        alpha=alpha,
        coef=tuple(float(c) for c in coef[:-1]),
        intercept=float(coef[-1]),
    )


def _penalised(
    method: str,
    x: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    inner: list[tuple[np.ndarray, np.ndarray]],
) -> Any:
    """A fitted ``RidgeCV`` or ``ElasticNetCV`` (penalty from the inner grouped folds)."""
    from sklearn.linear_model import ElasticNetCV, RidgeCV

    from analysis.mapping.penalised import ALPHAS, L1_RATIOS

    if method == "ridge":
        return RidgeCV(alphas=ALPHAS, cv=inner).fit(x, y, sample_weight=w)
    if method == "elastic_net":
        search = ElasticNetCV(l1_ratio=list(L1_RATIOS), cv=inner, max_iter=100_000)
        return search.fit(x, y, sample_weight=w)
    raise InputError(f"method must be one of {list(METHODS)}; got {method!r}")


def ols_oof(
    features: pd.DataFrame,
    y: np.ndarray,
    weights: np.ndarray,
    folds: Sequence[tuple[np.ndarray, np.ndarray]],
) -> np.ndarray:
    """Out-of-fold predictions of weighted OLS on given features (no selection), with the
    scaling and imputation refitted per fold as in :func:`lasso_ols_oof`."""
    keys = list(features.columns)
    raw = features.to_numpy(float)
    pred = np.full(len(y), np.nan)
    for train, test in folds:
        _, x_train, x_test = _scaled(raw[train], raw[test], keys)
        coef = _wls(x_train, y[train], weights[train])
        pred[test] = x_test @ coef[:-1] + coef[-1]
    return pred


def rule_key(column: str) -> str:
    """The feature key whose NaN rule a column follows (``ego_s_front`` -> ``s_front``)."""
    role, _, key = column.partition("_")
    return key if role in ("ego", "mia") and key else column


def _scaled(
    train: np.ndarray, test: np.ndarray, columns: Sequence[str], *, transformed: bool = False
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Columns usable in this fold and both parts scaled with the training part's scaling.

    Each column is scaled on its own training percentiles and imputed by its feature's rule
    (:mod:`analysis.mapping.scaling`), after its declared transform when ``transformed`` (and
    then clipped); columns undefined or constant in training are dropped.
    """
    usable, x_train, x_test = [], [], []
    clip = SCALED_CLIP if transformed else None
    for j, name in enumerate(columns):
        key = [rule_key(name)]
        transforms = declared_transforms(key) if transformed else None
        scaling = percentile_scaling(train[:, [j]], key, transforms=transforms)
        span = scaling[key[0]].span
        if not (np.isfinite(span) and span > 0):
            continue
        usable.append(j)
        x_train.append(apply_scaling(train[:, [j]], key, scaling, clip=clip)[:, 0])
        x_test.append(apply_scaling(test[:, [j]], key, scaling, clip=clip)[:, 0])
    if not usable:
        return [], np.zeros((len(train), 0)), np.zeros((len(test), 0))
    return usable, np.column_stack(x_train), np.column_stack(x_test)


def linear_oof(
    x: np.ndarray,
    y: np.ndarray,
    weights: np.ndarray,
    folds: Sequence[tuple[np.ndarray, np.ndarray]],
) -> np.ndarray:
    """Out-of-fold predictions of a weighted OLS line on one predictor (NaN -> training median)."""
    pred = np.full(len(y), np.nan)
    for train, test in folds:
        fill = float(np.nanmedian(x[train]))
        xt = np.where(np.isnan(x[train]), fill, x[train])
        xs = np.where(np.isnan(x[test]), fill, x[test])
        coef = _wls(xt[:, None], y[train], weights[train])
        pred[test] = xs * coef[0] + coef[1]
    return pred


def metrics(y: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Pearson r, Spearman ρ and mean absolute error of predictions."""
    from scipy.stats import pearsonr, spearmanr

    if np.ptp(pred) == 0:
        return {
            "pearson_r": float("nan"),
            "spearman_rho": float("nan"),
            "mae": float(np.mean(np.abs(y - pred))),
        }
    return {
        "pearson_r": float(pearsonr(y, pred).statistic),
        "spearman_rho": float(spearmanr(y, pred).statistic),
        "mae": float(np.mean(np.abs(y - pred))),
    }


def _pearson_rows(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Pearson r of every row of resampled (y, p) pairs at once."""
    yc = y - y.mean(axis=1, keepdims=True)
    pc = p - p.mean(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (yc * pc).sum(axis=1) / np.sqrt((yc**2).sum(axis=1) * (pc**2).sum(axis=1))


def cluster_bootstrap(
    y: np.ndarray,
    predictions: Mapping[str, np.ndarray],
    groups: np.ndarray,
    *,
    pairs: Sequence[tuple[str, str]],
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[dict[str, tuple[float, float]], dict[str, dict[str, float]]]:
    """Percentile intervals of r per model and of r differences per pair, resampling groups.

    Every replicate draws groups with replacement and takes all their scenarios, the same
    draw for every model (so the differences are paired).

    Returns
    -------
    (intervals, differences)
        ``intervals[model] = (low, high)``; ``differences["a - b"] = {"estimate", "low",
        "high", "p_le_0"}`` (the share of replicates in which a's r is not above b's).
    """
    rng = np.random.default_rng(seed)
    labels, codes = np.unique(groups, return_inverse=True)
    members = [np.flatnonzero(codes == g) for g in range(len(labels))]
    draws = rng.integers(0, len(labels), size=(n_boot, len(labels)))
    # Replicates differ in size (groups do): pad each to the largest and mask the padding.
    index_rows = [np.concatenate([members[g] for g in row]) for row in draws]
    width = max(len(r) for r in index_rows)
    idx = np.zeros((n_boot, width), dtype=np.int64)
    mask = np.zeros((n_boot, width), dtype=bool)
    for b, r in enumerate(index_rows):
        idx[b, : len(r)] = r
        mask[b, : len(r)] = True
    tail = (1 - level) / 2 * 100

    def r_boot(pred: np.ndarray) -> np.ndarray:
        yy = np.where(mask, y[idx], np.nan)
        pp = np.where(mask, pred[idx], np.nan)
        yc = yy - np.nanmean(yy, axis=1, keepdims=True)
        pc = pp - np.nanmean(pp, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.nansum(yc * pc, axis=1) / np.sqrt(
                np.nansum(yc**2, axis=1) * np.nansum(pc**2, axis=1)
            )

    boots = {name: r_boot(p) for name, p in predictions.items()}
    intervals = {
        name: (float(np.nanpercentile(r, tail)), float(np.nanpercentile(r, 100 - tail)))
        for name, r in boots.items()
    }
    point = {name: _pearson_rows(y[None, :], p[None, :])[0] for name, p in predictions.items()}
    differences = {}
    for model, base in pairs:
        diff = boots[model] - boots[base]
        differences[f"{model} - {base}"] = {
            "estimate": float(point[model] - point[base]),
            "low": float(np.nanpercentile(diff, tail)),
            "high": float(np.nanpercentile(diff, 100 - tail)),
            "p_le_0": float(np.nanmean(diff <= 0)),
        }
    return intervals, differences
