"""Ridge and elastic-net maps (the mapping's alternatives to OLS), penalty by inner grouped CV.

Every response of a clip shares the clip's features, so the squared loss over responses is,
up to a constant, the loss over clip means weighted by each clip's number of responses. Both
methods therefore run on the clip means with those weights: the same coefficients as on the
responses, at the cost of the clips. The penalty is chosen by an inner K-fold over the clips
(rows of the clip table, so grouped by clip), scikit-learn's :class:`~sklearn.linear_model.RidgeCV`
and :class:`~sklearn.linear_model.ElasticNetCV` doing the search, as maintained code for it.

Ridge with a fixed penalty is a linear smoother, so its leave-one-out and leave-one-clip-out
residuals have the same closed forms as OLS (:mod:`.regression`) with ``DᵀD + αP`` in place of
``DᵀD`` (``P`` the identity without the intercept). The elastic net has no such form: its
leave-one-clip-out errors refit it without each clip at the chosen penalty, and it reports no
leave-one-response-out error (None).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from analysis.mapping._groups import GroupIndex
from analysis.mapping.errors import MappingError

__all__ = ["ALPHAS", "L1_RATIOS", "PenalisedMap", "fit_penalised"]

#: Ridge penalties searched, in scikit-learn's convention on clip means weighted by responses.
ALPHAS = np.logspace(-3, 4, 36)
#: Elastic-net mixing ratios searched (1 would be the Lasso, excluded: that is the default).
L1_RATIOS = (0.1, 0.5, 0.9)


@dataclass(frozen=True)
class PenalisedMap:
    """A penalised map of several targets on one design.

    Attributes
    ----------
    coef : ndarray of shape (t, p + 1)
        Slopes then intercept per target (the :class:`~analysis.mapping.record.LinearMap`
        layout).
    loo : ndarray of shape (n, t) or None
        Leave-one-response-out residuals (ridge only).
    loco : ndarray of shape (n, t)
        Leave-one-clip-out residuals.
    penalty : dict
        ``alpha`` (one per map for ridge, one per target for the elastic net) and ``l1_ratio``.
    """

    coef: np.ndarray
    loo: np.ndarray | None
    loco: np.ndarray
    penalty: dict[str, object]


def fit_penalised(
    method: str,
    x_clip: np.ndarray,
    y: np.ndarray,
    clip_code: np.ndarray,
    *,
    inner_splits: int = 5,
    seed: int = 0,
) -> PenalisedMap:
    """Fit ``method`` (``"ridge"`` or ``"elastic_net"``) of every column of ``y``.

    Parameters
    ----------
    x_clip : ndarray of shape (n_clips, p)
        Scaled features of each clip.
    y : ndarray of shape (n, t)
        Ratings, one row per response.
    clip_code : ndarray of int, shape (n,)
        The clip (row of ``x_clip``) of each response.
    """
    index = GroupIndex(clip_code)
    counts = index.counts()
    x = np.asarray(x_clip, dtype=float)[index.labels]
    means = index.sum(y) / counts[:, None]
    if len(x) < inner_splits + 1:
        raise MappingError(
            f"{method} needs more rated clips than inner folds ({inner_splits}); got {len(x)}"
        )
    from sklearn.model_selection import KFold

    cv = list(KFold(inner_splits, shuffle=True, random_state=seed).split(x))
    if method == "ridge":
        return _ridge(x, y, means, counts, index, cv)
    if method == "elastic_net":
        return _elastic_net(x, y, means, counts, index, cv)
    raise MappingError(f"unknown penalised method {method!r}; expected 'ridge' or 'elastic_net'")


def _ridge(
    x: np.ndarray,
    y: np.ndarray,
    means: np.ndarray,
    counts: np.ndarray,
    index: GroupIndex,
    cv: list[tuple[np.ndarray, np.ndarray]],
) -> PenalisedMap:
    from sklearn.linear_model import RidgeCV

    alpha = float(RidgeCV(alphas=ALPHAS, cv=cv).fit(x, means, sample_weight=counts).alpha_)
    d = np.column_stack((x, np.ones(len(x))))  # one row per clip
    penalty = alpha * np.diag(np.r_[np.ones(x.shape[1]), 0.0])
    gram = d.T @ (counts[:, None] * d) + penalty
    beta = np.linalg.solve(gram, d.T @ (counts[:, None] * means))  # (k, t)
    rows = d[index.inverse]  # (n, k)
    residuals = y - rows @ beta
    leverage = np.einsum("ik,ik->i", rows, np.linalg.solve(gram, rows.T).T)
    loo = residuals / (1.0 - leverage)[:, None]
    # Without clip g: β - (G - m_g d_g d_gᵀ)⁻¹ d_g (Σ_g e)ᵀ, the OLS block identity with G
    # carrying the penalty (module docstring).
    m = counts[:, None, None] * d[:, :, None] * d[:, None, :]
    r = d[:, :, None] * index.sum(residuals)[:, None, :]
    delta = np.linalg.solve(gram[None] - m, r)  # (g, k, t)
    loco = residuals + np.einsum("gk,gkt->gt", d, delta)[index.inverse]
    return PenalisedMap(beta.T, loo, loco, {"alpha": alpha, "l1_ratio": 0.0})


def _elastic_net(
    x: np.ndarray,
    y: np.ndarray,
    means: np.ndarray,
    counts: np.ndarray,
    index: GroupIndex,
    cv: list[tuple[np.ndarray, np.ndarray]],
) -> PenalisedMap:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import ElasticNet, ElasticNetCV

    t = means.shape[1]
    coef = np.zeros((t, x.shape[1] + 1))
    pred_loco = np.zeros((len(x), t))
    alphas, ratios = [], []
    keep = np.ones(len(x), dtype=bool)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for j in range(t):  # one search per target (ten targets at most)
            search = ElasticNetCV(l1_ratio=list(L1_RATIOS), cv=cv, max_iter=50_000)
            search.fit(x, means[:, j], sample_weight=counts)
            alphas.append(float(search.alpha_))
            ratios.append(float(search.l1_ratio_))
            coef[j] = np.r_[search.coef_, search.intercept_]
            model = ElasticNet(alpha=search.alpha_, l1_ratio=search.l1_ratio_, max_iter=50_000)
            for g in range(len(x)):  # refit without each clip: no closed form exists
                keep[g] = False
                model.fit(x[keep], means[keep, j], sample_weight=counts[keep])
                pred_loco[g, j] = model.predict(x[g : g + 1])[0]
                keep[g] = True
    loco = y - pred_loco[index.inverse]
    return PenalisedMap(coef, None, loco, {"alpha": alphas, "l1_ratio": ratios})
