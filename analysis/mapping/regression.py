"""Ordinary least squares with intercept, and its exact cross-validated errors (DESIGN §6.4-5).

All targets share one design matrix, so one QR factorisation serves them all. Leave-one-out
residuals use the closed form ``e_i / (1 - h_ii)`` (``h`` the hat matrix diagonal), which equals
refitting without sample ``i``. Leave-one-group-out (grouped by clip) uses the block form of
the same identity: with ``G = DᵀD``, ``M_g = D_gᵀD_g`` and ``r_g = D_gᵀe_g``, the fit without
group ``g`` is ``β - (G - M_g)⁻¹ r_g``, so its residuals on ``g`` are ``e_g + D_g (G - M_g)⁻¹ r_g``:
one small batched solve for all groups instead of one refit per group.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from analysis.mapping._groups import GroupIndex, outer_rows
from analysis.mapping.errors import MappingError

__all__ = [
    "OLSResult",
    "add_intercept",
    "grouped_cv_residuals",
    "loocv_residuals",
    "ols",
]

_RANK_RTOL = 1e-10


def add_intercept(x: np.ndarray) -> np.ndarray:
    """Design matrix: ``x`` of shape (n, p) with a column of ones appended, shape (n, p + 1)."""
    x = np.asarray(x, dtype=float)
    return np.hstack([x, np.ones((x.shape[0], 1))])


class OLSResult:
    """Least-squares fit of several targets on one design.

    Attributes
    ----------
    coef : ndarray of shape (n_targets, p + 1)
        Slopes in column order, then the intercept (paper eqs. 6-8 layout).
    residuals : ndarray of shape (n, n_targets)
        ``y - D β``.
    leverage : ndarray of shape (n,)
        Diagonal of the hat matrix ``D (DᵀD)⁻¹ Dᵀ``.
    """

    __slots__ = ("coef", "leverage", "residuals")

    def __init__(self, coef: np.ndarray, residuals: np.ndarray, leverage: np.ndarray) -> None:
        self.coef = coef
        self.residuals = residuals
        self.leverage = leverage


def ols(x: np.ndarray, y: np.ndarray, *, names: list[str] | None = None) -> OLSResult:
    """OLS with intercept of every column of ``y`` on ``x``.

    Parameters
    ----------
    x : ndarray of shape (n, p)
        Scaled features (no intercept column; it is added).
    y : ndarray of shape (n, n_targets)
    names : list of str, optional
        Feature names, only to name collinear features in the error.

    Raises
    ------
    MappingError
        If ``n < p + 1`` or the design is rank deficient (collinear or constant features).
    """
    d = add_intercept(x)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    n, k = d.shape
    if n < k:
        raise MappingError(f"{n} samples cannot determine {k - 1} slopes and an intercept")
    q, r = np.linalg.qr(d)
    diag = np.abs(np.diag(r))
    bad = np.flatnonzero(diag <= _RANK_RTOL * diag.max())
    if bad.size:
        who = [names[j] if names and j < len(names) else f"column {j}" for j in bad]
        raise MappingError(
            f"the design is rank deficient: {who} are constant or a linear combination of the "
            "other features over the rated clips"
        )
    beta = solve_triangular(r, q.T @ y)  # (k, t)
    residuals = y - d @ beta
    leverage = np.einsum("ij,ij->i", q, q)
    return OLSResult(beta.T, residuals, leverage)


def loocv_residuals(fit: OLSResult) -> np.ndarray:
    """Leave-one-out prediction errors ``e_i / (1 - h_ii)``, shape (n, n_targets).

    Raises
    ------
    MappingError
        If a sample has leverage 1 (the fit without it is undetermined).
    """
    one_minus_h = 1.0 - fit.leverage
    bad = np.flatnonzero(one_minus_h <= 1e-10)
    if bad.size:
        raise MappingError(
            f"sample(s) {bad[:5].tolist()} have leverage 1: without them the regression is "
            "undetermined (too few rated clips for the number of features)"
        )
    return fit.residuals / one_minus_h[:, None]


def grouped_cv_residuals(x: np.ndarray, fit: OLSResult, groups: np.ndarray) -> np.ndarray:
    """Leave-one-group-out prediction errors, shape (n, n_targets).

    Parameters
    ----------
    x : ndarray of shape (n, p)
        The features ``fit`` was fitted on.
    fit : OLSResult
    groups : ndarray of shape (n,)
        Group label of each sample (the clip id): the whole group is left out together.

    Raises
    ------
    MappingError
        If leaving some group out makes the design singular (too few groups).
    """
    d = add_intercept(x)
    index = GroupIndex(groups)
    codes, inverse = index.labels, index.inverse
    k = d.shape[1]
    d_first = d[index.first]  # (g, k)
    # Responses of one clip share its features: then D_gᵀD_g = m_g d_g d_gᵀ and D_gᵀe_g =
    # d_g (Σ e)ᵀ, sums over groups instead of over rows (same result, far less memory).
    shared = bool(np.array_equal(d, d_first[inverse]))
    if shared:
        m = index.counts()[:, None, None] * outer_rows(d_first, d_first)
        r = outer_rows(d_first, index.sum(fit.residuals))
    else:
        m = index.sum(outer_rows(d, d))  # (g, k, k): D_gᵀ D_g
        r = index.sum(outer_rows(d, fit.residuals))  # (g, k, t): D_gᵀ e_g
    left_out = (d.T @ d)[None, :, :] - m
    ranks = np.linalg.matrix_rank(left_out, hermitian=True)
    singular = np.flatnonzero(ranks < k)
    if singular.size:
        raise MappingError(
            f"leaving out group(s) {codes[singular[:5]].tolist()} leaves too few distinct "
            f"samples to fit {k - 1} slopes and an intercept (need more rated clips)"
        )
    delta = np.linalg.solve(left_out, r)  # (g, k, t)
    if shared:
        return fit.residuals + np.einsum("gk,gkt->gt", d_first, delta)[inverse]
    return fit.residuals + (d[:, :, None] * delta[inverse]).sum(axis=1)
