"""PCA of the six behaviour ratings with the sign rule of DESIGN §6.6.

Covariance PCA (the ratings share one scale, so they are not standardised). Eigenvectors are
only defined up to sign; PC1 is oriented so that ``careful`` loads positively, which makes a
high PC1 score (and so ``S_TDBM``) mean *safe*. The other components are oriented so that their
largest-magnitude loading is positive, only to make results reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.keys import BEHAVIOR_KEYS
from analysis.mapping.errors import MappingError

__all__ = ["CAREFUL_INDEX", "PCAResult", "behavior_pca", "orient_components", "pca_scores"]

CAREFUL_INDEX = BEHAVIOR_KEYS.index("careful")


@dataclass(frozen=True)
class PCAResult:
    """Principal components of ratings.

    Attributes
    ----------
    mean : ndarray of shape (k,)
        Mean rating per behaviour.
    components : ndarray of shape (k, k)
        Row ``c`` is the unit loading vector of PC ``c + 1``, by decreasing variance.
    explained_variance : ndarray of shape (k,)
        Variance of each PC's scores (``n - 1`` denominator) [rating²].
    explained_variance_ratio : ndarray of shape (k,)
        ``explained_variance / explained_variance.sum()``; sums to 1.
    """

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    explained_variance_ratio: np.ndarray


def orient_components(components: np.ndarray, *, careful_index: int = CAREFUL_INDEX) -> np.ndarray:
    """Apply the sign rule to one or a stack of component matrices.

    Parameters
    ----------
    components : ndarray of shape (..., k, k)
        Rows are components.
    careful_index : int
        Column of ``careful``; PC1's loading there is made >= 0.

    Returns
    -------
    ndarray of shape (..., k, k)
    """
    c = np.array(components, dtype=float, copy=True)
    biggest = np.take_along_axis(c, np.abs(c).argmax(axis=-1)[..., None], axis=-1)[..., 0]
    signs = np.where(biggest < 0, -1.0, 1.0)
    # PC1: careful decides; if careful's loading is exactly 0, fall back to the rule above.
    careful = c[..., 0, careful_index]
    signs[..., 0] = np.where(careful < 0, -1.0, np.where(careful > 0, 1.0, signs[..., 0]))
    return c * signs[..., None]


def behavior_pca(ratings: np.ndarray, *, careful_index: int = CAREFUL_INDEX) -> PCAResult:
    """PCA of behaviour ratings.

    Parameters
    ----------
    ratings : ndarray of shape (n, k)
        One row per response, columns in ``BEHAVIOR_KEYS`` order (-3..3).
    careful_index : int
        Column of ``careful`` for the sign rule.
    """
    r = np.asarray(ratings, dtype=float)
    if r.ndim != 2 or r.shape[0] < 2:
        raise MappingError(f"PCA needs at least 2 responses of shape (n, k); got {r.shape}")
    mean = r.mean(axis=0)
    cov = np.cov(r, rowvar=False)
    values, vectors = np.linalg.eigh(cov)  # ascending
    values = np.clip(values[::-1], 0.0, None)
    components = orient_components(vectors[:, ::-1].T, careful_index=careful_index)
    total = values.sum()
    if total <= 0:
        raise MappingError("every behaviour rating is constant: PCA is undefined")
    return PCAResult(mean, components, values, values / total)


def pca_scores(ratings: np.ndarray, pca: PCAResult) -> np.ndarray:
    """Scores of ratings (n, k) on every component, shape (n, k)."""
    return (np.asarray(ratings, dtype=float) - pca.mean[None, :]) @ pca.components.T
