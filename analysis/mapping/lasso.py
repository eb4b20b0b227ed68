"""Lasso convergence values (paper §IV-B, Fig. 4) and the feature selection of DESIGN §6.3.

For target ``b_i`` and feature ``f_j`` the convergence value is the largest penalty α at which
``β_ij`` is still non-zero along the Lasso path. It is read off the exact LARS-Lasso path
(:func:`sklearn.linear_model.lars_path_gram`, ``method="lasso"``): a coefficient is zero until the
knot at which its feature enters, and non-zero just below it, so the value is the α of that knot
(strictly, the supremum of the α at which it is non-zero).

The α convention is scikit-learn :class:`~sklearn.linear_model.Lasso`'s,
``(1 / (2 n)) ||y - b - X w||² + α ||w||₁`` with an unpenalised intercept ``b``: the path runs
on centred ``X`` and ``y`` and its knots are the correlations divided by ``n``. So a ``Lasso``
fitted with ``alpha`` a little above a feature's value leaves it at zero and one a little below
makes it non-zero (the tests check exactly that against a brute-force grid).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from sklearn import config_context
from sklearn.exceptions import ConvergenceWarning
from sklearn.linear_model import lars_path_gram

from analysis.mapping.errors import MappingError

__all__ = ["lasso_convergence", "lasso_convergence_grouped", "select_features"]


def lasso_convergence(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Largest Lasso penalty at which each coefficient is non-zero.

    Parameters
    ----------
    x : ndarray of shape (n_samples, n_features)
        Scaled features. Columns with zero variance never enter (value NaN).
    y : ndarray of shape (n_samples, n_targets)
        Targets (ratings).

    Returns
    -------
    ndarray of shape (n_targets, n_features)
        α in scikit-learn ``Lasso``'s convention; NaN where the coefficient is zero along the
        whole path (a feature that never enters, or one with zero variance).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if x.ndim != 2 or y.shape[0] != x.shape[0]:
        raise MappingError(
            f"x must be (n, p) and y (n, t) with the same n; got {x.shape}, {y.shape}"
        )
    return lasso_convergence_grouped(x, np.ones(x.shape[0]), y)


def lasso_convergence_grouped(
    x_group: np.ndarray, counts: np.ndarray, y_sums: np.ndarray
) -> np.ndarray:
    """:func:`lasso_convergence` for samples that come in groups sharing their features.

    Responses of one clip share the clip's features, so the centred Gram matrix and ``Xᵀy``
    are sums over clips: ``Σ_c m_c (x_c - x̄)(x_c - x̄)ᵀ`` and ``Σ_c (x_c - x̄) (Σ_{i∈c} y_i)ᵀ``.
    The result equals :func:`lasso_convergence` on the expanded rows.

    Parameters
    ----------
    x_group : ndarray of shape (n_groups, n_features)
        Features of each group (clip).
    counts : ndarray of shape (n_groups,)
        Samples per group ``m_c``.
    y_sums : ndarray of shape (n_groups, n_targets)
        Per-group sums of the targets.
    """
    xg = np.asarray(x_group, dtype=float)
    m = np.asarray(counts, dtype=float)
    sums = np.asarray(y_sums, dtype=float)
    n = m.sum()
    xc = xg - (m @ xg) / n
    # Σ_c m_c xc = 0, so the target means drop out of Xᵀy.
    gram_all = xc.T @ (m[:, None] * xc)
    scale = max(1.0, float(np.abs(xg).max(initial=0.0))) ** 2
    live = np.flatnonzero(np.diag(gram_all) / n > 1e-12 * scale)
    out = np.full((sums.shape[1], xg.shape[1]), np.nan)
    if live.size == 0:
        return out
    # The Gram form costs O(n p²) once instead of O(n p) per knot and target.
    gram = gram_all[np.ix_(live, live)]
    xy = xc[:, live].T @ sums
    for i in range(sums.shape[1]):  # one path per target; there are ten targets
        with warnings.catch_warnings():
            # Duplicate rows (every response of a clip shares its features) can make LARS
            # report a degenerate active set at the tail of the path; knots stay exact.
            warnings.simplefilter("ignore", ConvergenceWarning)
            # Arguments are built here, so sklearn's per-call validation is skipped.
            with config_context(skip_parameter_validation=True):
                alphas, _, coefs = lars_path_gram(
                    xy[:, i], gram, n_samples=int(round(n)), method="lasso"
                )
        nonzero = coefs != 0.0  # (p_live, n_knots); column k is beta at knot alphas[k]
        entered = nonzero.any(axis=1)
        first = np.argmax(nonzero, axis=1)  # first knot with a non-zero coefficient
        # Non-zero at knot k means non-zero on (alphas[k], alphas[k-1]): the supremum is the
        # knot before, where the feature entered.
        out[i, live] = np.where(entered, alphas[np.maximum(first - 1, 0)], np.nan)
    return out


def select_features(
    log10_alpha: np.ndarray,
    feature_keys: Sequence[str],
    *,
    threshold: float,
    aggregate: str = "max",
) -> tuple[str, ...]:
    """Features whose convergence values over a group of targets reach a threshold.

    Parameters
    ----------
    log10_alpha : ndarray of shape (n_targets, n_features)
        log10 of :func:`lasso_convergence` for the group's targets (NaN = never non-zero).
    feature_keys : sequence of str, length n_features
    threshold : float
        Minimum aggregated log10 α.
    aggregate : {"max", "median", "min"}
        Combination over the group's targets; NaN counts as -inf.

    Returns
    -------
    tuple of str
        Selected features, most robust (largest aggregated value) first.
    """
    values = np.where(np.isnan(log10_alpha), -np.inf, log10_alpha)
    if aggregate == "max":
        agg = values.max(axis=0)
    elif aggregate == "min":
        agg = values.min(axis=0)
    elif aggregate == "median":
        agg = np.median(values, axis=0)
    else:
        raise MappingError(f"aggregate must be 'max', 'median' or 'min'; got {aggregate!r}")
    order = np.argsort(-agg, kind="stable")
    return tuple(feature_keys[j] for j in order if agg[j] >= threshold)
