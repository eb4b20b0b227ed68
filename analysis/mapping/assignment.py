"""Which clips a participant rates: the balanced rule and the adaptive (D-optimal) rule.

*Balanced* (the default, as psiTurk and oTree do it): the clips of lowest load (stored
responses plus assignments still held), ties broken by the participant's own random keys.

*Adaptive* spends each rating where it most sharpens the fitted mapping.

The mapping (docs/mapping.md) is ordinary least squares of each rating on a clip's scaled
behaviour features plus an intercept. With ``z_c`` the design row of clip ``c`` (the scaled
features and a 1) and ``n_c`` the ratings it has, the coefficients' covariance is
``σ² M⁻¹`` with the information matrix ``M = Σ_c n_c z_c z_cᵀ``. A design is *D-optimal* when it
maximises ``det M``, i.e. minimises the volume of the coefficients' confidence ellipsoid, for
every rating target at once (the six behaviours share one design). One more rating of clip
``c`` multiplies ``det M`` by ``1 + z_cᵀ M⁻¹ z_c`` (matrix determinant lemma), so the greedy
step gives the next rating to the clip of largest *prediction variance* ``z_cᵀ M⁻¹ z_c``: the
clip the current design knows least about.

*Bayesian* D-optimality adds a prior precision ``λ I`` to ``M`` (a Gaussian prior on the
coefficients in scaled units), so the rule is defined before a single rating exists, and the
first picks are the clips farthest from the origin in every direction.

Because the intercept is in the design, ``det M`` changes only by a constant factor under any
affine rescaling of a feature, so the choice does not depend on the p5/p95 scaling a later fit
will use (up to the small prior): scaling over the whole clip pool is as good as any.

D-optimal designs for a linear model sit on the edge of the feature cloud. Three constraints
keep a study valid (:class:`AdaptiveRule`):

* a **random share** of every participant's clips is drawn uniformly from the pool, so every
  region of the feature space keeps being rated and a model that is wrong in the middle still
  shows it (the design never collapses onto a few extreme clips);
* a **minimum per clip**: clips with fewer than ``min_per_clip`` ratings (stored plus held)
  are served before any other non-random pick, so every clip gets enough ratings for
  inter-rater reliability (Krippendorff's α needs two per clip) and for the p5/p95 scaling
  to cover the pool;
* **no repeats**: a participant never gets a clip twice (the greedy step removes a picked clip
  from the candidates);
* a **load cap**: the D-optimal rule skips clips already rated more than ``max_load_ratio``
  times the mean, which spreads its picks over the edge of the cloud instead of a few
  vertices.

Everything here is a pure function of arrays; :mod:`app.services.loads` supplies the loads.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from analysis.mapping.errors import MappingError
from analysis.mapping.scaling import apply_scaling, percentile_scaling

__all__ = [
    "AdaptiveRule",
    "choose_adaptive",
    "choose_balanced",
    "design_rows",
    "greedy_d_optimal",
    "information_matrix",
    "log_det_information",
]


@dataclass(frozen=True)
class AdaptiveRule:
    """Settings of the adaptive assignment.

    Attributes
    ----------
    random_share : float, default 0.3
        Share of each participant's clips drawn uniformly at random from the pool
        (rounded to the nearest whole clip). 0.3 of 10 clips = 3.
    min_per_clip : int, default 2
        Ratings (stored + held) every clip gets before the D-optimal rule chooses freely.
    prior_precision : float, default 1.0
        ``λ`` of the prior ``λ I`` added to the information matrix [1 / (scaled unit)²].
    max_load_ratio : float, default 2.5
        A clip whose load exceeds this multiple of the mean load is not picked by the
        D-optimal rule (the random share may still draw it). Without a cap the rule piles
        hundreds of ratings onto the few most extreme clips; when ratings saturate at the
        ends of the scale there, the fitted map drifts from the pool's average relation
        (docs/survey.md, "Adaptive assignment", has the measured trade-off).
    """

    random_share: float = 0.3
    min_per_clip: int = 2
    prior_precision: float = 1.0
    max_load_ratio: float = 2.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.random_share <= 1.0:
            raise MappingError(f"random_share must be in [0, 1]; got {self.random_share}")
        if self.min_per_clip < 0:
            raise MappingError(f"min_per_clip must be ≥ 0; got {self.min_per_clip}")
        if not self.prior_precision > 0.0:
            raise MappingError(f"prior_precision must be > 0; got {self.prior_precision}")
        if not self.max_load_ratio >= 1.0:
            raise MappingError(f"max_load_ratio must be ≥ 1; got {self.max_load_ratio}")


def design_rows(features: np.ndarray, keys: Sequence[str]) -> np.ndarray:
    """Design rows ``[scaled features…, 1]`` of a clip pool, scaled over the pool itself.

    Parameters
    ----------
    features : ndarray of shape (n_clips, n_features)
        Raw features [feature units], NaN where undefined (imputed as the fit does).
    keys : sequence of str
        The feature keys of the columns (the behaviour features of the model to be fitted).

    Returns
    -------
    ndarray of shape (n_clips, n_features + 1)
    """
    x = np.asarray(features, dtype=float)
    scaling = percentile_scaling(x, keys)
    scaled = apply_scaling(x, keys, scaling)
    return np.hstack([scaled, np.ones((scaled.shape[0], 1))])


def information_matrix(
    design: np.ndarray, counts: np.ndarray, prior_precision: float
) -> np.ndarray:
    """``λ I + Σ_c n_c z_c z_cᵀ``, shape (k, k), for design rows (n_clips, k) and counts."""
    z = np.asarray(design, dtype=float)
    n = np.asarray(counts, dtype=float)
    return prior_precision * np.eye(z.shape[1]) + (z * n[:, None]).T @ z


def log_det_information(design: np.ndarray, counts: np.ndarray, prior_precision: float) -> float:
    """``log det`` of :func:`information_matrix`: the D-criterion (larger is better)."""
    sign, logdet = np.linalg.slogdet(information_matrix(design, counts, prior_precision))
    return float(logdet) if sign > 0 else float("-inf")


def greedy_d_optimal(
    design: np.ndarray,
    counts: np.ndarray,
    n: int,
    *,
    candidates: np.ndarray,
    prior_precision: float,
    tie_keys: np.ndarray,
) -> np.ndarray:
    """Choose ``n`` distinct clips among ``candidates``, one at a time, each maximising ``det M``.

    Parameters
    ----------
    design : ndarray of shape (n_clips, k)
        Design rows (:func:`design_rows`).
    counts : ndarray of shape (n_clips,)
        Ratings each clip already has (stored + held), which make up the current ``M``.
    n : int
        How many clips to pick; at most ``candidates.sum()``.
    candidates : ndarray of bool, shape (n_clips,)
        Clips that may be picked.
    prior_precision : float
        ``λ`` (see :class:`AdaptiveRule`).
    tie_keys : ndarray of shape (n_clips,)
        Random keys in [0, 1) that break exact ties (equal prediction variance).

    Returns
    -------
    ndarray of int, shape (n,)
        Clip indices in the order picked.
    """
    z = np.asarray(design, dtype=float)
    m_inv = np.linalg.inv(information_matrix(z, counts, prior_precision))
    free = np.asarray(candidates, dtype=bool).copy()
    if n > free.sum():
        raise MappingError(f"cannot pick {n} clips from {int(free.sum())} candidates")
    picked = np.empty(n, dtype=int)
    # One pass per pick: each choice changes M, which the next choice must see. n is the
    # number of clips a participant gets (~10); every pass is vectorised over the pool.
    for i in range(n):
        variance = np.einsum("ci,ij,cj->c", z, m_inv, z)
        score = np.where(free, variance, -np.inf)
        best = score.max()
        tied = free & (score >= best - 1e-12 * max(1.0, abs(best)))
        chosen = int(np.flatnonzero(tied)[np.argmax(tie_keys[tied])])
        picked[i] = chosen
        free[chosen] = False
        # Sherman–Morrison: (M + z zᵀ)⁻¹ from M⁻¹ without a new inversion.
        u = m_inv @ z[chosen]
        m_inv -= np.outer(u, u) / (1.0 + z[chosen] @ u)
    return picked


def choose_balanced(loads: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """One participant's ``n`` clips of lowest load; indices in presentation order.

    Parameters
    ----------
    loads : ndarray of shape (n_clips,)
        Stored responses + held assignments per clip, in a fixed clip order (the caller's
        order, e.g. sorted ids, so the seed alone decides the tie-breaks).
    n : int
        Clips for this participant (``min(n, n_clips)`` are returned).
    rng : numpy Generator
        The participant's own generator.
    """
    load = np.asarray(loads, dtype=float)
    tie_keys = rng.random(load.size)
    ranked = np.lexsort((tie_keys, load))  # by load, then by the random key
    chosen = ranked[: min(n, load.size)]
    return chosen[rng.permutation(chosen.size)]


def choose_adaptive(
    design: np.ndarray,
    loads: np.ndarray,
    n: int,
    rule: AdaptiveRule,
    rng: np.random.Generator,
) -> np.ndarray:
    """One participant's ``n`` clips under :class:`AdaptiveRule`; indices in presentation order.

    Order of filling: the random share first (uniform over the pool), then clips still below
    ``min_per_clip`` (the most informative of them first), then the D-optimal rule over the
    rest. Every pick updates the information matrix the next pick sees; the returned clips are
    shuffled, so the position of a clip says nothing about why it was chosen.

    Parameters
    ----------
    design : ndarray of shape (n_clips, k)
        Design rows of the active pool.
    loads : ndarray of shape (n_clips,)
        Stored responses + held assignments per clip.
    n : int
        Clips for this participant (``min(n, n_clips)`` are returned).
    rule : AdaptiveRule
    rng : numpy Generator
        The participant's own generator (assignment is reproducible from their seed).
    """
    z = np.asarray(design, dtype=float)
    counts = np.asarray(loads, dtype=float).copy()
    n_clips = z.shape[0]
    n = min(n, n_clips)
    tie_keys = np.asarray(rng.random(size=int(n_clips)))
    n_random = int(round(rule.random_share * n))
    chosen = list(rng.choice(n_clips, size=n_random, replace=False)) if n_random else []
    free = np.ones(n_clips, dtype=bool)
    free[chosen] = False
    counts[chosen] += 1

    def pick(k: int, among: np.ndarray) -> None:
        got = greedy_d_optimal(
            z,
            counts,
            k,
            candidates=among,
            prior_precision=rule.prior_precision,
            tie_keys=tie_keys,
        )
        chosen.extend(got.tolist())
        free[got] = False
        counts[got] += 1

    under_floor = free & (counts < rule.min_per_clip)
    if n - len(chosen) > 0 and under_floor.any():
        pick(min(n - len(chosen), int(under_floor.sum())), under_floor)
    if n - len(chosen) > 0:
        capped = counts > rule.max_load_ratio * max(counts.mean(), 1.0)
        among = free & ~capped
        if among.sum() < n - len(chosen):
            among = free.copy()
        pick(n - len(chosen), among)
    out = np.asarray(chosen, dtype=int)
    return out[rng.permutation(out.size)]
