"""Summaries over seeds: means with 95 % bootstrap intervals, paired differences, targets.

Every interval is a percentile bootstrap over *seeds* (the unit of replication: one seed is
one traffic realisation, the same for every policy), ``n_boot`` resamples from a generator
seeded by ``seed`` and the cell's name, so a summary is reproducible and independent of the
order in which cells are computed. Paired statistics resample the seeds jointly for the two
policies (the seeds both have), which keeps the pairing.

- per situation × policy × metric: mean and interval;
- per situation × policy × reference (``autonovi``, ``tdbm-blind``) × metric: the mean paired
  difference ``policy - reference`` and its interval, and the relative change of the means
  ``mean(policy) / mean(reference) - 1`` with its interval (NaN when the reference's mean is 0);
- oracle recovery per situation and reference: ``(ref - online) / (ref - oracle)`` of the mean
  exposure, with its interval (NaN when the oracle does not improve on the reference);
- the share of seeds in which each policy's ego is exposed (``exposure_high_risk_s > 0``).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from analysis.errors import InputError

__all__ = [
    "REFERENCES",
    "SUMMARY_METRICS",
    "TARGET_AUC",
    "TARGET_HISTORY_S",
    "bootstrap_mean",
    "bootstrap_paired",
    "summarise",
    "targets",
]

#: The metrics the summary reports (columns of ``episodes.csv``).
SUMMARY_METRICS: tuple[str, ...] = (
    "exposure_high_risk_s",
    "exposure_all_s",
    "collisions",
    "collisions_ego_at_fault",
    "collisions_not_at_fault",
    "emergency_s",
    "rss_short_s",
    "share_overridden",
    "min_ttc_s",
    "min_ttc_high_risk_s",
    "tet15_high_risk_s",
    "tit15_high_risk_s2",
    "tet3_high_risk_s",
    "tit3_high_risk_s2",
    "tet15_all_s",
    "tit15_all_s2",
    "tet3_all_s",
    "tit3_all_s2",
    "share_thw_lt1_following",
    "share_thw_lt1_followed_by_high_risk",
    "max_drac_mps2",
    "time_within_dt_s",
    "mean_speed_mps",
    "progress_m",
    "lane_changes",
    "comfortable",
    "ttc_hist_ge0_s",
    "ttc_hist_ge1_s",
    "ttc_hist_ge15_s",
    "ttc_hist_ge2_s",
    "ttc_hist_ge3_s",
    "ttc_hist_ge5_s",
    "ttc_hist_ge10_s",
)

#: Paired differences are taken against these policies.
REFERENCES: tuple[str, ...] = ("autonovi", "tdbm-blind")


def _rng(seed: int, *names: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32("/".join(names).encode())])


def _interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    a = (1.0 - level) / 2.0
    finite = samples[np.isfinite(samples)]
    if finite.size == 0:
        return np.nan, np.nan
    lo, hi = np.quantile(finite, [a, 1.0 - a])
    return float(lo), float(hi)


def bootstrap_mean(
    x: np.ndarray, *, n_boot: int, rng: np.random.Generator, level: float = 0.95
) -> tuple[float, float, float]:
    """Mean of ``x`` and its percentile-bootstrap interval (NaN for an empty ``x``)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return np.nan, np.nan, np.nan
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    lo, hi = _interval(x[idx].mean(axis=1), level)
    return float(x.mean()), lo, hi


def bootstrap_paired(
    a: np.ndarray, b: np.ndarray, *, n_boot: int, rng: np.random.Generator, level: float = 0.95
) -> dict[str, float]:
    """Paired comparison of ``a`` against ``b`` (same seeds, same order).

    Returns the mean difference ``mean(a - b)`` and its interval, and the relative change
    ``mean(a) / mean(b) - 1`` and its interval (NaN when ``mean(b) == 0``), both from the
    same joint resamples of the pairs.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise InputError(f"paired samples must have the same shape; got {a.shape}, {b.shape}")
    if a.size == 0:
        return {k: np.nan for k in ("diff", "diff_low", "diff_high", "rel", "rel_low", "rel_high")}
    idx = rng.integers(0, a.size, size=(n_boot, a.size))
    ma, mb = a[idx].mean(axis=1), b[idx].mean(axis=1)
    d_lo, d_hi = _interval(ma - mb, level)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(mb != 0, ma / np.where(mb != 0, mb, 1.0) - 1.0, np.nan)
    r_lo, r_hi = _interval(rel, level)
    mean_b = float(b.mean())
    return {
        "diff": float((a - b).mean()),
        "diff_low": d_lo,
        "diff_high": d_hi,
        "rel": float(a.mean() / mean_b - 1.0) if mean_b != 0 else np.nan,
        "rel_low": r_lo if mean_b != 0 else np.nan,
        "rel_high": r_hi if mean_b != 0 else np.nan,
    }


def _paired_frame(ep: pd.DataFrame, sit: str, p: str, ref: str, metric: str) -> pd.DataFrame:
    a = ep[(ep.situation == sit) & (ep.policy == p)].set_index("seed")[metric]
    b = ep[(ep.situation == sit) & (ep.policy == ref)].set_index("seed")[metric]
    both = pd.concat([a.rename("a"), b.rename("b")], axis=1, join="inner").sort_index()
    return both


def summarise(
    episodes: pd.DataFrame,
    *,
    metrics: Sequence[str] = SUMMARY_METRICS,
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, Any]:
    """The summary of ``episodes.csv`` rows (see module docstring) as a JSON-ready dict.

    Raises
    ------
    InputError
        If a needed column is missing (naming it).
    """
    need = ["situation", "policy", "seed"]
    missing = [c for c in need if c not in episodes.columns]
    if missing:
        raise InputError(f"episodes lack column(s) {missing}")
    metrics = [m for m in metrics if m in episodes.columns]
    ep = episodes.copy()
    ep["situation"] = ep["situation"].astype(str)
    cells: list[dict[str, Any]] = []
    paired: list[dict[str, Any]] = []
    recovery: list[dict[str, Any]] = []
    exposed: list[dict[str, Any]] = []
    situations = sorted(ep["situation"].unique())
    for sit in situations:
        here = ep[ep.situation == sit]
        policies = sorted(here["policy"].unique())
        for p in policies:
            sub = here[here.policy == p].sort_values("seed")
            for m in metrics:
                mean, lo, hi = bootstrap_mean(
                    sub[m].to_numpy(float), n_boot=n_boot, rng=_rng(seed, sit, p, m), level=level
                )
                cells.append(
                    {"situation": sit, "policy": p, "metric": m, "n": int(len(sub)),
                     "mean": mean, "ci_low": lo, "ci_high": hi}
                )  # fmt: skip
            if "exposure_high_risk_s" in sub:
                e = sub["exposure_high_risk_s"].to_numpy(float)
                exposed.append(
                    {"situation": sit, "policy": p, "n": int(e.size),
                     "seeds_exposed": int((e > 0).sum()),
                     "share_exposed": float((e > 0).mean()) if e.size else np.nan}
                )  # fmt: skip
        for ref in REFERENCES:
            if ref not in policies:
                continue
            for p in policies:
                if p == ref:
                    continue
                for m in metrics:
                    both = _paired_frame(ep, sit, p, ref, m)
                    r = bootstrap_paired(
                        both["a"].to_numpy(), both["b"].to_numpy(), n_boot=n_boot,
                        rng=_rng(seed, sit, p, ref, m), level=level,
                    )  # fmt: skip
                    paired.append(
                        {"situation": sit, "policy": p, "reference": ref, "metric": m,
                         "n": int(len(both)), **r}
                    )  # fmt: skip
            if {"tdbm-online", "tdbm-oracle"} <= set(policies):
                recovery.append(_recovery(ep, sit, ref, n_boot, seed, level))
    return {
        "level": level,
        "n_boot": n_boot,
        "bootstrap_seed": seed,
        "unit": "seed",
        "cells": cells,
        "paired": paired,
        "oracle_recovery": recovery,
        "exposed": exposed,
    }


def _recovery(
    ep: pd.DataFrame, sit: str, ref: str, n_boot: int, seed: int, level: float
) -> dict[str, Any]:
    """Share of the oracle's exposure reduction (vs ``ref``) that tdbm-online achieves."""
    m = "exposure_high_risk_s"
    rows = []
    for p in (ref, "tdbm-online", "tdbm-oracle"):
        rows.append(ep[(ep.situation == sit) & (ep.policy == p)].set_index("seed")[m].rename(p))
    t = pd.concat(rows, axis=1, join="inner").sort_index()
    r, on, orc = (t[c].to_numpy(float) for c in (ref, "tdbm-online", "tdbm-oracle"))

    def share(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        den = a - c
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 0, (a - b) / np.where(den > 0, den, 1.0), np.nan)

    point = float(share(np.array([r.mean()]), np.array([on.mean()]), np.array([orc.mean()]))[0])
    if len(t):
        idx = _rng(seed, sit, ref, "recovery").integers(0, len(t), size=(n_boot, len(t)))
        boot = share(r[idx].mean(1), on[idx].mean(1), orc[idx].mean(1))
        lo, hi = _interval(boot, level)
    else:
        lo = hi = np.nan
    return {"situation": sit, "reference": ref, "n": int(len(t)), "recovery": point,
            "ci_low": lo, "ci_high": hi}  # fmt: skip


def _cell(summary: dict[str, Any], sit: str, p: str, m: str) -> dict[str, Any] | None:
    for c in summary["cells"]:
        if c["situation"] == sit and c["policy"] == p and c["metric"] == m:
            return c
    return None


def _pair(summary: dict[str, Any], sit: str, p: str, ref: str, m: str) -> dict[str, Any] | None:
    for c in summary["paired"]:
        if (c["situation"], c["policy"], c["reference"], c["metric"]) == (sit, p, ref, m):
            return c
    return None


#: Least online AUC of the risk weight at :data:`TARGET_HISTORY_S` of history.
TARGET_AUC = 0.85
#: The history [s] at which the AUC target is read (a key of ``auc_by_history_s``).
TARGET_HISTORY_S = "5"


def _halves(pr: dict[str, Any] | None) -> bool:
    """A paired exposure comparison that halves the reference's mean, its interval below 0."""
    return pr is not None and bool(pr["rel"] <= -0.5 and pr["diff_high"] < 0)


def targets(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The closed loop's targets for ``tdbm-online`` per situation, each met or not, with the
    numbers (docs/navigation.md, "Targets"; written down before the held-out run):

    - online AUC of ``ρ`` >= 0.85 at 5 s of history (``summary["identification"]``);
    - exposure to high-risk drivers <= 50 % of AutonoVi's and of blind's, the paired interval
      excluding 0; the target applies only where the oracle itself gets there
      (``applies`` False otherwise: the scene leaves identification nothing to halve);
    - >= 70 % of the oracle's reduction, against either reference (``applies`` False where
      the oracle does not lower the reference's exposure: there is no reduction to recover);
    - ``exposure_all_s`` no worse than blind's (mean paired difference <= 0);
    - 0 ego-at-fault collisions;
    - mean speed loss <= 5 % against either reference.

    Each row's ``unit`` says what its ``value`` is: ``auc``, ``share`` (a relative change or
    a fraction), ``s`` (seconds) or ``count``.
    """
    out: list[dict[str, Any]] = []
    sits = sorted({c["situation"] for c in summary["cells"]})
    ident = summary.get("identification", {})
    for sit in sits:
        row = ident.get(sit, {}).get("auc_by_history_s", {}).get(TARGET_HISTORY_S)
        if row is not None:
            auc = row["auc"]
            out.append(
                {"situation": sit, "unit": "auc", "target": f"online AUC >= {TARGET_AUC} at "
                 f"{TARGET_HISTORY_S} s of history", "value": auc,
                 "ci": [row["low"], row["high"]],
                 "met": bool(auc is not None and np.isfinite(auc) and auc >= TARGET_AUC)}
            )  # fmt: skip
        for ref in REFERENCES:
            pr = _pair(summary, sit, "tdbm-online", ref, "exposure_high_risk_s")
            if pr is None:
                continue
            oracle = _pair(summary, sit, "tdbm-oracle", ref, "exposure_high_risk_s")
            out.append(
                {"situation": sit, "unit": "share",
                 "target": f"exposure -50% vs {ref}, CI excludes 0",
                 "value": pr["rel"], "ci": [pr["diff_low"], pr["diff_high"]],
                 "met": _halves(pr), "applies": oracle is None or _halves(oracle)}
            )  # fmt: skip
        for rec in summary["oracle_recovery"]:
            if rec["situation"] == sit:
                v = rec["recovery"]
                out.append(
                    {"situation": sit, "unit": "share",
                     "target": f"recovers >= 70% of oracle's reduction vs {rec['reference']}",
                     "value": v, "ci": [rec["ci_low"], rec["ci_high"]],
                     "met": bool(np.isfinite(v) and v >= 0.7), "applies": bool(np.isfinite(v))}
                )  # fmt: skip
        pa = _pair(summary, sit, "tdbm-online", "tdbm-blind", "exposure_all_s")
        if pa is not None:
            out.append(
                {"situation": sit, "unit": "s", "target": "exposure_all_s no worse than tdbm-blind",
                 "value": pa["diff"], "ci": [pa["diff_low"], pa["diff_high"]],
                 "met": bool(pa["diff"] <= 0)}
            )  # fmt: skip
        col = _cell(summary, sit, "tdbm-online", "collisions_ego_at_fault")
        if col is not None:
            out.append(
                {"situation": sit, "unit": "count", "target": "0 ego-at-fault collisions",
                 "value": col["mean"] * col["n"], "met": bool(col["mean"] == 0)}
            )  # fmt: skip
        for ref in REFERENCES:
            sp = _pair(summary, sit, "tdbm-online", ref, "mean_speed_mps")
            if sp is not None:
                out.append(
                    {"situation": sit, "unit": "share", "target": f"mean speed loss <= 5% vs {ref}",
                     "value": sp["rel"], "met": bool(sp["rel"] >= -0.05)}
                )  # fmt: skip
    return out
