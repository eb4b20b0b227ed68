"""Adaptive against balanced clip assignment, by simulation (docs/survey.md).

    .venv/bin/python bench/assignment.py [--seeds 20] [--seed-offset 100] [--clips 300]
                                         [--sweep 1.5,2,2.5,3,inf] [--raters model|type]

A study is simulated participant by participant. Each participant gets ``--per`` clips from a
pool of ``--clips`` 15-s windows of the SUMO sample traffic, by the balanced rule (lowest load)
or the adaptive rule, both the functions the survey calls
(:mod:`analysis.mapping.assignment`), and answers every clip. After every ``--step``
participants the behaviour map ``B_behavior`` (the paper's five behaviour features) is refitted
by OLS and its participant-bootstrap 95% intervals are computed, as a fit does.

Raters (``--raters``):

* ``model`` (default): a known model, the paper-2018 behaviour scores of the clip, plus a
  per-rater bias per behaviour (N(0, 0.5²)), plus noise (N(0, 0.8²)), rounded and clipped to
  −3…3. About one clip in twenty scores beyond the scale, so ratings saturate there as real
  ratings do. The linear map the fit uses is then the right model.
* ``type``: the style-perceiving raters of ``tdbm simulate-raters --answer-from type``
  (:mod:`analysis.simulation.perception`): each window's driver type and parameters, a rater's
  scale use, bias and noise, and 10 % inattentive raters answering at random (kept: this bench
  has no attention checks). The linear map on the paper's features is then a misspecified
  model, as it is with real raters.

The truth a fit should recover is each clip's *expected* rating, computed exactly for ``model``
(the rounding and clipping make it a non-linear function of the model's score) and by
Gauss–Hermite quadrature over the raters' scale use and bias for ``type``.

Reported over ``--seeds`` seeds starting at ``--seed-offset`` (the pool is fixed; raters, noise
and the rules' random keys vary with the seed). The rule's defaults were chosen with
``--sweep`` on seeds 0–5, so the default report (seeds 100–119) is held out:

* **ratings needed** to bring the mean interval width of ``B_behavior`` (its 36 numbers) below
  a target; the targets are the median width balanced assignment reaches at three reference
  budgets; the ratio adaptive / balanced with a 95% bootstrap interval over seeds;
* at equal budgets, the **leave-one-clip-out** MAE of the behaviour ratings (as a fit reports
  it), and the MAE of the fitted map against the true expected rating over the whole pool.

Every fit here uses one scaling, the pool's own p5/p95, so widths are comparable across budgets
and rules (a real fit scales over the clips rated so far; once every clip has its minimum
ratings the two coincide). Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import norm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.keys import BEHAVIOR_KEYS  # noqa: E402
from analysis.mapping import paper_2018, predict  # noqa: E402
from analysis.mapping.assignment import (  # noqa: E402
    AdaptiveRule,
    choose_adaptive,
    choose_balanced,
    design_rows,
)
from analysis.mapping.bootstrap import (  # noqa: E402
    bootstrap_estimates,
    participant_stats,
    percentile_interval,
)
from analysis.mapping.regression import grouped_cv_residuals, ols  # noqa: E402
from analysis.simulation.perception import PerceptionModel, Rater, draw_raters  # noqa: E402

TRACKS = REPO / "analysis" / "data" / "sample_traffic.txt.gz"
#: The paper's behaviour features, held fixed so the comparison is about the design alone.
BEHAVIOR_FEATURES = ("s_center", "v_nei", "s_front", "v_avg", "j_l")
RATER_BIAS_SD = 0.5
RATER_NOISE_SD = 0.8
SCALE = np.arange(-3, 4)


def clip_pool(n_clips: int, seed: int = 12345) -> pd.DataFrame:
    """Raw features of ``n_clips`` 15-s windows of the sample traffic (a fixed pool)."""
    from analysis.features import compute_features
    from analysis.readers import read_tracks

    feats = compute_features(read_tracks(TRACKS)[0], window_s=15.0)
    if n_clips > len(feats):
        raise SystemExit(f"--clips {n_clips}: the sample traffic has {len(feats)} windows")
    rows = np.sort(np.random.default_rng(seed).choice(len(feats), n_clips, replace=False))
    return feats.iloc[rows].reset_index(drop=True)


def expected_rating(score: np.ndarray, sd: float) -> np.ndarray:
    """E[clip(rint(score + e), −3, 3)] for e ~ N(0, sd²), elementwise (exact)."""
    # P(rating = k) for an inner k is P(k − ½ < score + e < k + ½); the ends take the tails.
    edges = np.concatenate([[-np.inf], SCALE[:-1] + 0.5, [np.inf]])
    cdf = norm.cdf((edges[None, None, :] - score[..., None]) / sd)
    return (np.diff(cdf, axis=-1) * SCALE).sum(axis=-1)


def type_style(pool: pd.DataFrame, model: PerceptionModel) -> np.ndarray:
    """The perception model's noise-free behaviour ratings of each window's driver."""
    from analysis.simulation import SAMPLE_TRAFFIC_TYPES, read_driver_types
    from analysis.simulation.perception import expected_ratings

    table = expected_ratings(read_driver_types(SAMPLE_TRAFFIC_TYPES), model)
    return table.loc[pool["vehicle_id"].to_numpy(), list(BEHAVIOR_KEYS)].to_numpy(float)


def type_truth(style: np.ndarray, model: PerceptionModel, nodes: int = 24) -> np.ndarray:
    """E[rating] of a random rater of ``--raters type``: attentive raters' expectation over scale
    use (log-normal) and bias (normal) by Gauss–Hermite quadrature; inattentive raters answer
    uniformly on −3…3, whose mean is 0."""
    x, w = np.polynomial.hermite_e.hermegauss(nodes)  # weight exp(−x²/2)
    w = w / w.sum()
    total = np.zeros_like(style)
    for xs, ws in zip(x, w, strict=True):
        scale = np.exp(model.scale_use_sd * xs)
        for xb, wb in zip(x, w, strict=True):
            total += ws * wb * expected_rating(scale * style + model.bias_sd * xb, model.noise_sd)
    return (1.0 - model.inattentive_share) * total


@dataclass(frozen=True)
class Study:
    """What every simulated study shares."""

    design: np.ndarray  # (n_clips, 6) scaled behaviour features + intercept
    scores: np.ndarray  # (n_clips, 6) the raters' latent scores (model: the known model's)
    truth: np.ndarray  # (n_clips, 6) expected ratings
    per: int
    step: int
    max_participants: int
    equal_budgets: tuple[int, ...]
    n_boot: int
    #: None: ``--raters model``; else the perception model of ``--raters type``
    perception: PerceptionModel | None = None


def _rate(
    study: Study, chosen: np.ndarray, rater: Rater | None, rng: np.random.Generator
) -> np.ndarray:
    """One participant's ratings of the clips ``chosen`` (behaviours, −3…3); ``rater`` is the
    participant's style under ``--raters type``, None under ``--raters model``."""
    if rater is None:
        bias = rng.normal(0.0, RATER_BIAS_SD, size=6)
        noise = rng.normal(0.0, RATER_NOISE_SD, size=(chosen.size, 6))
        return np.clip(np.rint(study.scores[chosen] + bias + noise), -3, 3)
    if rater.inattentive:
        return rng.integers(-3, 4, size=(chosen.size, 6)).astype(float)
    assert study.perception is not None
    noise = rng.normal(0.0, study.perception.noise_sd, size=(chosen.size, 6))
    latent = rater.scale_use * study.scores[chosen] + rater.behavior_bias + noise
    return np.clip(np.rint(latent), -3, 3)


@dataclass
class Trace:
    budgets: np.ndarray  # ratings at each refit
    widths: np.ndarray  # mean 95% interval width of B_behavior (inf while undetermined)
    loco_mae: dict[int, float]  # budget -> leave-one-clip-out MAE
    truth_mae: dict[int, float]  # budget -> MAE of the fitted map vs the expected rating


def simulate(study: Study, rule: AdaptiveRule | None, seed: int) -> Trace:
    """One study; ``rule`` None is balanced assignment."""
    n_clips = study.design.shape[0]
    rng = np.random.default_rng([seed, 7])
    loads = np.zeros(n_clips)
    clips: list[np.ndarray] = []
    ratings: list[np.ndarray] = []
    raters: list[np.ndarray] = []
    budgets, widths, loco, vs_truth = [], [], {}, {}
    styles = (
        None
        if study.perception is None
        else draw_raters(study.max_participants, seed=seed, model=study.perception)
    )
    for p in range(study.max_participants):  # participants arrive one after the other
        own = np.random.default_rng([seed, p])  # the participant's own seed, as in the survey
        if rule is None:
            chosen = choose_balanced(loads, study.per, own)
        else:
            chosen = choose_adaptive(study.design, loads, study.per, rule, own)
        loads[chosen] += 1
        ratings.append(_rate(study, chosen, None if styles is None else styles[p], rng))
        clips.append(chosen)
        raters.append(np.full(chosen.size, p))
        if (p + 1) % study.step:
            continue
        c, y = np.concatenate(clips), np.concatenate(ratings)
        d = study.design[c]
        budgets.append(c.size)
        widths.append(_mean_width(d, y, np.concatenate(raters), study.n_boot, seed))
        if c.size in study.equal_budgets:
            fit = ols(d[:, :-1], y)
            loco[c.size] = float(np.abs(grouped_cv_residuals(d[:, :-1], fit, c)).mean())
            vs_truth[c.size] = float(np.abs(study.design @ fit.coef.T - study.truth).mean())
    return Trace(np.array(budgets), np.array(widths), loco, vs_truth)


def _mean_width(d: np.ndarray, y: np.ndarray, who: np.ndarray, n_boot: int, seed: int) -> float:
    if np.linalg.matrix_rank(d) < d.shape[1]:
        return float("inf")
    # The attention half of the statistics is not used here: pass a one-column stand-in.
    stats = participant_stats(d, y, d[:, :1], y[:, :1], who)
    est = bootstrap_estimates(stats, n_boot, seed)
    if est.failed.mean() > 0.05:  # too few distinct clips per resample yet
        return float("inf")
    low, high = percentile_interval(est.behavior, 0.95)
    return float(np.mean(high - low))


def needed(trace: Trace, target: float) -> float:
    """Ratings at the first refit whose width is below ``target`` (NaN if never)."""
    below = np.flatnonzero(trace.widths < target)
    return float(trace.budgets[below[0]]) if below.size else float("nan")


def width_at(trace: Trace, budget: int) -> float:
    return float(trace.widths[np.searchsorted(trace.budgets, budget)])


def ratio_interval(a: np.ndarray, b: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """``Σa / Σb`` over seeds and its 95% bootstrap interval (seeds resampled as pairs)."""
    idx = np.random.default_rng(seed).integers(0, a.size, size=(2000, a.size))
    reps = a[idx].sum(axis=1) / b[idx].sum(axis=1)
    return float(a.sum() / b.sum()), *np.percentile(reps, [2.5, 97.5]).tolist()


def report(
    study: Study, balanced: list[Trace], adaptive: list[Trace], label: str, max_ratings: int
) -> None:
    print(f"\n{label}\n")
    print(
        "| target width (balanced median at) | ratings needed: balanced | adaptive "
        "| adaptive / balanced [95% CI] | fewer ratings |"
    )
    print("| --- | --- | --- | --- | --- |")
    for ref in study.equal_budgets:
        target = float(np.median([width_at(t, ref) for t in balanced]))
        nb = np.array([needed(t, target) for t in balanced])
        na = np.array([needed(t, target) for t in adaptive])
        ok = np.isfinite(nb) & np.isfinite(na)
        if not ok.all():
            print(
                f"| {target:.3f} ({ref} ratings) | | | {int((~ok).sum())} seeds never "
                f"reached it within {max_ratings} ratings | |"
            )
            continue
        r, lo, hi = ratio_interval(na, nb)
        print(
            f"| {target:.3f} ({ref} ratings) | {nb.mean():.0f} | {na.mean():.0f} "
            f"| {r:.2f} [{lo:.2f}, {hi:.2f}] | {100 * (1 - r):.0f}% |"
        )
    print()
    print(
        "| budget | LOCO MAE: balanced | adaptive | MAE vs expected rating: balanced | adaptive |"
    )
    print("| --- | --- | --- | --- | --- |")
    for ref in study.equal_budgets:
        lb, la = (np.mean([t.loco_mae[ref] for t in ts]) for ts in (balanced, adaptive))
        tb, ta = (np.mean([t.truth_mae[ref] for t in ts]) for ts in (balanced, adaptive))
        print(f"| {ref} | {lb:.4f} | {la:.4f} | {tb:.4f} | {ta:.4f} |")


def main(argv: list[str] | None = None) -> None:
    default = AdaptiveRule()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seed-offset", type=int, default=100)
    ap.add_argument("--clips", type=int, default=300)
    ap.add_argument("--per", type=int, default=10, help="clips per participant")
    ap.add_argument("--step", type=int, default=5, help="participants between refits")
    ap.add_argument("--max-ratings", type=int, default=6000)
    ap.add_argument("--n-boot", type=int, default=200)
    ap.add_argument("--reference-budgets", default="1500,3000,4500")
    ap.add_argument("--random-share", type=float, default=default.random_share)
    ap.add_argument("--min-per-clip", type=int, default=default.min_per_clip)
    ap.add_argument("--prior-precision", type=float, default=default.prior_precision)
    ap.add_argument("--max-load-ratio", type=float, default=default.max_load_ratio)
    ap.add_argument("--sweep", default="", help="comma-separated max_load_ratio values to compare")
    ap.add_argument(
        "--score-scale",
        type=float,
        default=1.0,
        help="multiply the known model's scores (0.5: almost no rating saturates)",
    )
    ap.add_argument(
        "--raters",
        choices=("model", "type"),
        default="model",
        help="model: the known model plus bias and noise; type: style-perceiving raters",
    )
    args = ap.parse_args(argv)
    rule = AdaptiveRule(
        random_share=args.random_share,
        min_per_clip=args.min_per_clip,
        prior_precision=args.prior_precision,
        max_load_ratio=args.max_load_ratio,
    )

    t0 = time.perf_counter()
    pool = clip_pool(args.clips)
    perception = PerceptionModel() if args.raters == "type" else None
    if perception is None:
        scores = predict(paper_2018(), pool).behavior[list(BEHAVIOR_KEYS)].to_numpy(float)
        scores = scores * args.score_scale
        truth = expected_rating(scores, float(np.hypot(RATER_BIAS_SD, RATER_NOISE_SD)))
    else:
        scores = type_style(pool, perception)
        truth = type_truth(scores, perception)
    study = Study(
        design=design_rows(pool[list(BEHAVIOR_FEATURES)].to_numpy(float), BEHAVIOR_FEATURES),
        scores=scores,
        truth=truth,
        perception=perception,
        per=args.per,
        step=args.step,
        max_participants=args.max_ratings // args.per,
        equal_budgets=tuple(int(b) for b in args.reference_budgets.split(",")),
        n_boot=args.n_boot,
    )
    seeds = range(args.seed_offset, args.seed_offset + args.seeds)
    balanced = [simulate(study, None, s) for s in seeds]
    rules = (
        [replace(rule, max_load_ratio=float(r)) for r in args.sweep.split(",")]
        if args.sweep
        else [rule]
    )
    adaptive = {r: [simulate(study, r, s) for s in seeds] for r in rules}
    elapsed = time.perf_counter() - t0

    saturated = float((np.abs(scores) > 3).any(axis=1).mean())
    print(
        f"pool {args.clips} clips ({100 * saturated:.0f}% with a latent score beyond ±3), "
        f"{args.per} clips per participant, seeds {seeds.start}–{seeds.stop - 1}, a refit "
        f"every {args.step * args.per} ratings, {args.n_boot} bootstrap replicates; raters: "
        + (
            f"known model × {args.score_scale} + bias sd {RATER_BIAS_SD} + noise sd "
            f"{RATER_NOISE_SD}"
            if perception is None
            else "style-perceiving (analysis.simulation.perception defaults: bias sd "
            f"{perception.bias_sd}, scale-use sd {perception.scale_use_sd}, noise sd "
            f"{perception.noise_sd}, {100 * perception.inattentive_share:.0f}% inattentive)"
        )
        + f"; {elapsed:.0f} s"
    )
    for r, traces in adaptive.items():
        label = (
            f"adaptive: random share {r.random_share}, min {r.min_per_clip} per clip, "
            f"prior precision {r.prior_precision}, max load ratio {r.max_load_ratio}"
        )
        report(study, balanced, traces, label, args.max_ratings)


if __name__ == "__main__":
    main()
