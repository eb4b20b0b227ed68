"""Sums over groups of rows (per clip, per participant) without sorting or Python loops."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["GroupIndex", "outer_rows"]


class GroupIndex:
    """Which group each of n rows belongs to, and sums of row values per group.

    Parameters
    ----------
    labels : ndarray of shape (n,)
        Group label per row (any sortable values).

    Attributes
    ----------
    labels : ndarray of shape (g,)
        Distinct labels, sorted.
    inverse : ndarray of int, shape (n,)
        Group number of each row (index into ``labels``).
    first : ndarray of int, shape (g,)
        Index of the first row of each group.
    """

    def __init__(self, labels: np.ndarray) -> None:
        self.labels, self.first, self.inverse = np.unique(
            np.asarray(labels), return_index=True, return_inverse=True
        )
        n = self.inverse.size
        # A sparse 0/1 indicator (g x n): one sparse-dense product sums any row values per group.
        self._indicator = sp.csr_matrix(
            (np.ones(n), (self.inverse, np.arange(n))), shape=(self.labels.size, n)
        )

    @property
    def n_groups(self) -> int:
        return int(self.labels.size)

    def counts(self) -> np.ndarray:
        """Rows per group, shape (g,)."""
        return np.bincount(self.inverse, minlength=self.n_groups).astype(float)

    def sum(self, values: np.ndarray) -> np.ndarray:
        """Per-group sums of ``values`` of shape (n, ...), returned with shape (g, ...)."""
        v = np.asarray(values, dtype=float)
        flat = v.reshape(v.shape[0], -1)
        return np.asarray(self._indicator @ flat).reshape((self.n_groups,) + v.shape[1:])


def outer_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise outer products: ``out[i] = a[i] b[i]ᵀ``, shape (n, p, q)."""
    return a[:, :, None] * b[:, None, :]
