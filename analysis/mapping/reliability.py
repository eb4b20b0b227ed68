"""Inter-rater reliability per rated quantity: Krippendorff's α for interval data.

Chosen over ICC(2,k) because a survey gives each participant only some clips: α needs no
complete raters × clips table, it uses every clip rated at least twice. With ``m_u`` ratings
``v`` of clip ``u``, ``n = Σ m_u`` over those clips, and squared differences over ordered pairs,

``α = 1 - (n - 1) Σ_u [Σ_{i≠j∈u} (v_i - v_j)² / (m_u - 1)] / Σ_{i≠j} (v_i - v_j)²``,

and ``Σ_{i≠j} (v_i - v_j)² = 2 (m Σv² - (Σv)²)``, so everything is a per-clip sum
(Krippendorff, *Computing Krippendorff's alpha-reliability*, 2011). α = 1 is perfect agreement,
0 is agreement at chance level.
"""

from __future__ import annotations

import numpy as np

__all__ = ["krippendorff_alpha_interval"]


def krippendorff_alpha_interval(values: np.ndarray, units: np.ndarray) -> np.ndarray:
    """Krippendorff's α (interval metric) for several rated quantities at once.

    Parameters
    ----------
    values : ndarray of shape (n, t) or (n,)
        Ratings, one row per response; NaN = not rated (ignored).
    units : ndarray of shape (n,)
        What was rated (the clip id) per row.

    Returns
    -------
    ndarray of shape (t,) (or a 0-d array for 1-d input)
        α per column; NaN when no clip has two ratings or the pairable ratings do not vary.
    """
    v = np.asarray(values, dtype=float)
    squeeze = v.ndim == 1
    if squeeze:
        v = v[:, None]
    _, inverse = np.unique(np.asarray(units), return_inverse=True)
    ok = ~np.isnan(v)
    n_units = inverse.max() + 1 if inverse.size else 0
    out = np.full(v.shape[1], np.nan)
    for j in range(v.shape[1]):  # one pass per rated quantity (ten); the sums are vectorised
        u = inverse[ok[:, j]]
        x = v[ok[:, j], j]
        m = np.bincount(u, minlength=n_units).astype(float)
        s1 = np.bincount(u, weights=x, minlength=n_units)
        s2 = np.bincount(u, weights=x * x, minlength=n_units)
        pairable = m >= 2
        n = m[pairable].sum()
        if n < 2:
            continue
        within = 2.0 * (m[pairable] * s2[pairable] - s1[pairable] ** 2) / (m[pairable] - 1.0)
        total = 2.0 * (n * s2[pairable].sum() - s1[pairable].sum() ** 2)
        if total <= 0:
            continue
        out[j] = 1.0 - (n - 1.0) * within.sum() / total
    return out[0] if squeeze else out
