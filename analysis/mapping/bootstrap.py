"""Bootstrap intervals that resample participants, not responses.

Responses of one participant are correlated (one person's leniency shows in all their ratings),
so the resampling unit is the participant: each replicate draws participants with replacement
and keeps all of their responses. Every estimate here is a function of per-participant sums:

* OLS: ``DᵀD`` and ``DᵀY`` are sums over responses;
* PCA: the covariance of ratings comes from ``Σ r``, ``Σ r rᵀ`` and the count;
* ``S_TDBM``: regressing the PC1 score ``(r - r̄)·v`` on ``D`` needs ``DᵀR v - (Dᵀ1)(r̄·v)``.

So a replicate is a weighted sum of per-participant statistics with integer weights (how often
each participant was drawn): all replicates come from one matrix product and batched solves
and eigendecompositions, never from refitting. The feature scaling and the selected features
are held fixed (intervals are conditional on them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.mapping._groups import GroupIndex, outer_rows
from analysis.mapping.pca import CAREFUL_INDEX, orient_components

__all__ = [
    "ParticipantStats",
    "ReplicateEstimates",
    "bootstrap_estimates",
    "participant_stats",
    "percentile_interval",
    "replicate_estimates",
    "resample_weights",
]


@dataclass(frozen=True)
class ParticipantStats:
    """Per-participant sums, P participants.

    Attributes
    ----------
    count : ndarray of shape (P,)
    gram_b, xty_b : ndarray of shape (P, kb, kb), (P, kb, 6)
        ``DᵀD`` and ``DᵀR`` of the behaviour design (with intercept column last).
    gram_a, xty_a : ndarray of shape (P, ka, ka), (P, ka, 4)
        Same for the attention design and ratings.
    s1, s2 : ndarray of shape (P, 6), (P, 6, 6)
        ``Σ r`` and ``Σ r rᵀ`` of behaviour ratings.
    """

    count: np.ndarray
    gram_b: np.ndarray
    xty_b: np.ndarray
    gram_a: np.ndarray
    xty_a: np.ndarray
    s1: np.ndarray
    s2: np.ndarray


@dataclass(frozen=True)
class ReplicateEstimates:
    """Estimates per replicate, B replicates (NaN rows for singular replicates).

    Attributes
    ----------
    behavior : ndarray of shape (B, 6, kb)
    attention : ndarray of shape (B, 4, ka)
    s_tdbm : ndarray of shape (B, 1, kb)
    evr : ndarray of shape (B, 6)
    failed : ndarray of bool, shape (B,)
    """

    behavior: np.ndarray
    attention: np.ndarray
    s_tdbm: np.ndarray
    evr: np.ndarray
    failed: np.ndarray


def participant_stats(
    design_b: np.ndarray,
    ratings_b: np.ndarray,
    design_a: np.ndarray,
    ratings_a: np.ndarray,
    participant: np.ndarray,
) -> ParticipantStats:
    """Per-participant sums of every statistic the estimates need.

    Parameters
    ----------
    design_b : ndarray of shape (n, kb)
        Behaviour design with intercept column.
    ratings_b : ndarray of shape (n, 6)
    design_a : ndarray of shape (n, ka)
    ratings_a : ndarray of shape (n, 4)
    participant : ndarray of shape (n,)
        Participant id per response.
    """
    index = GroupIndex(participant)
    rb = np.asarray(ratings_b, dtype=float)
    ra = np.asarray(ratings_a, dtype=float)
    return ParticipantStats(
        count=index.counts(),
        gram_b=index.sum(outer_rows(design_b, design_b)),
        xty_b=index.sum(outer_rows(design_b, rb)),
        gram_a=index.sum(outer_rows(design_a, design_a)),
        xty_a=index.sum(outer_rows(design_a, ra)),
        s1=index.sum(rb),
        s2=index.sum(outer_rows(rb, rb)),
    )


def resample_weights(
    n_participants: int, n_boot: int, seed: int | np.random.Generator
) -> np.ndarray:
    """How often each participant is drawn in each replicate, shape (n_boot, P), rows sum to P.

    ``seed`` may be a Generator, so replicates can be drawn in chunks from one stream.
    """
    rng = np.random.default_rng(seed)
    drawn = rng.integers(0, n_participants, size=(n_boot, n_participants))
    # Counting draws per row with one bincount over offset indices: same distribution as a
    # multinomial, several times faster for thousands of participants.
    offset = drawn + n_participants * np.arange(n_boot)[:, None]
    counts = np.bincount(offset.ravel(), minlength=n_boot * n_participants)
    return counts.reshape(n_boot, n_participants).astype(float)


def bootstrap_estimates(
    stats: ParticipantStats, n_boot: int, seed: int, *, chunk: int = 256
) -> ReplicateEstimates:
    """``n_boot`` participant-resampling replicates, drawn and solved ``chunk`` at a time.

    The weights matrix is ``n_boot x P``; chunking bounds it at ``chunk x P`` floats whatever
    ``n_boot`` is. The draws come from one generator in order, so the result does not depend
    on ``chunk``.
    """
    rng = np.random.default_rng(seed)
    parts = []
    for start in range(0, n_boot, chunk):  # a handful of chunks; each is vectorised
        weights = resample_weights(stats.count.size, min(chunk, n_boot - start), rng)
        parts.append(replicate_estimates(stats, weights))
    return ReplicateEstimates(
        behavior=np.concatenate([p.behavior for p in parts]),
        attention=np.concatenate([p.attention for p in parts]),
        s_tdbm=np.concatenate([p.s_tdbm for p in parts]),
        evr=np.concatenate([p.evr for p in parts]),
        failed=np.concatenate([p.failed for p in parts]),
    )


def _weighted(weights: np.ndarray, stat: np.ndarray) -> np.ndarray:
    return (weights @ stat.reshape(stat.shape[0], -1)).reshape((weights.shape[0],) + stat.shape[1:])


def _solve(gram: np.ndarray, rhs: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """Batched solve; singular replicates (a resample without enough distinct clips) -> NaN."""
    out = np.full(rhs.shape, np.nan)
    ok = ~failed
    if ok.any():
        out[ok] = np.linalg.solve(gram[ok], rhs[ok])
    return out


def replicate_estimates(
    stats: ParticipantStats, weights: np.ndarray, *, careful_index: int = CAREFUL_INDEX
) -> ReplicateEstimates:
    """Every bootstrap estimate for given participant weights.

    Parameters
    ----------
    stats : ParticipantStats
    weights : ndarray of shape (B, P)
        Non-negative weights (bootstrap counts; all ones reproduces the full-sample fit).
    careful_index : int
        Column of ``careful`` for PC1's sign.
    """
    gb = _weighted(weights, stats.gram_b)
    ga = _weighted(weights, stats.gram_a)
    kb, ka = gb.shape[-1], ga.shape[-1]
    failed = (np.linalg.matrix_rank(gb, hermitian=True) < kb) | (
        np.linalg.matrix_rank(ga, hermitian=True) < ka
    )
    xty_b = _weighted(weights, stats.xty_b)
    beta_b = _solve(gb, xty_b, failed)  # (B, kb, 6)
    beta_a = _solve(ga, _weighted(weights, stats.xty_a), failed)

    n = weights @ stats.count  # (B,)
    s1 = weights @ stats.s1  # (B, 6)
    s2 = _weighted(weights, stats.s2)
    mean = s1 / n[:, None]
    cov = (s2 - np.einsum("bi,bj->bij", s1, s1) / n[:, None, None]) / (n - 1.0)[:, None, None]
    values, vectors = np.linalg.eigh(cov)
    values = np.clip(values[:, ::-1], 0.0, None)
    components = orient_components(
        np.swapaxes(vectors[:, :, ::-1], 1, 2), careful_index=careful_index
    )
    evr = values / values.sum(axis=1, keepdims=True)
    v1 = components[:, 0, :]  # (B, 6)
    # Dᵀ(PC1 score) = DᵀR v1 - (Dᵀ1)(r̄·v1); Dᵀ1 is the intercept column of DᵀD.
    rhs = (
        np.einsum("bkj,bj->bk", xty_b, v1) - gb[:, :, -1] * np.einsum("bj,bj->b", mean, v1)[:, None]
    )
    beta_s = _solve(gb, rhs[:, :, None], failed)  # (B, kb, 1)
    return ReplicateEstimates(
        behavior=np.swapaxes(beta_b, 1, 2),
        attention=np.swapaxes(beta_a, 1, 2),
        s_tdbm=np.swapaxes(beta_s, 1, 2),
        evr=evr,
        failed=failed,
    )


def percentile_interval(samples: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval over axis 0, ignoring NaN replicates: (low, high).

    Where every replicate failed the bounds are NaN (``null`` in the payload, with
    ``n_failed == n_boot`` saying why) rather than a warning.
    """
    tail = 50.0 * (1.0 - level)
    ok = ~np.isnan(samples).all(axis=0)
    low = np.full(samples.shape[1:], np.nan)
    high = np.full(samples.shape[1:], np.nan)
    if ok.any():
        kept = samples[:, ok]
        # nanpercentile works column by column; plain percentile is vectorised (no NaN: the
        # usual case, no replicate failed).
        pct = np.nanpercentile if np.isnan(kept).any() else np.percentile
        bounds = pct(kept, [tail, 100.0 - tail], axis=0)
        low[ok], high[ok] = bounds[0], bounds[1]
    return low, high
