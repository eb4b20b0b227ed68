"""``fit_tdbm``: every step of DESIGN §6 from responses and clip features to a :class:`Fit`.

Order: validate -> scale (percentiles over the rated clips, NaN treatment of :mod:`.scaling`)
-> Lasso convergence of all ten targets on all ten features -> feature sets (given, or by
threshold) -> OLS maps -> leave-one-out and leave-one-clip-out errors -> PCA of the behaviour
ratings -> ``S_TDBM`` -> participant bootstrap -> Krippendorff's α.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, DEFAULT_FEATURE_SET, RATING_RANGES
from analysis.mapping.bootstrap import (
    bootstrap_estimates,
    participant_stats,
    percentile_interval,
)
from analysis.mapping.errors import MappingError
from analysis.mapping.lasso import lasso_convergence_grouped, select_features
from analysis.mapping.pca import behavior_pca, pca_scores
from analysis.mapping.penalised import fit_penalised
from analysis.mapping.record import (
    TARGET_KEYS,
    BootstrapSummary,
    Fit,
    FitParams,
    LinearMap,
    check_feature_set,
)
from analysis.mapping.regression import add_intercept, grouped_cv_residuals, loocv_residuals, ols
from analysis.mapping.reliability import krippendorff_alpha_interval
from analysis.mapping.scaling import (
    RATE_MIN_WINDOW_S,
    SCALED_CLIP,
    FeatureScaling,
    apply_scaling,
    declared_transforms,
    percentile_scaling,
)

__all__ = ["NAN_TREATMENT", "RATING_RANGES", "fit_tdbm", "validate_inputs"]

NAN_TREATMENT = (
    "s_front NaN (no leader) -> p95 of the rated clips (scaled 1.0: 'no leader' = "
    "'far'; the same for thw_mean, thw_min, ttc_min, s_front_min and d_nei_min); any other "
    "NaN feature -> median of the rated clips; identical in fit and predict (stored as "
    "scaling.fill); predictions name the features they imputed. A feature with the inverse "
    "transform (thw_*, ttc_min, ttc2d_min, act_min) is 0 when NaN: no leader, no looming"
)


def validate_inputs(
    responses: pd.DataFrame,
    clip_features: pd.DataFrame,
    *,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Check and normalise the two input tables.

    Parameters
    ----------
    responses : DataFrame
        One row per response: ``participant_id``, ``clip_id``, the ten rating keys (integers in
        their ranges), optionally ``response_id``.
    clip_features : DataFrame
        One row per clip: ``clip_id`` (column or index) and the keys of ``feature_set`` (raw
        units, NaN where undefined).
    feature_set : {"paper", "extended"}

    Returns
    -------
    responses, clip_features : DataFrame
        ``clip_features`` indexed by ``clip_id`` and restricted to the rated clips, in order of
        first appearance in ``responses``.
    """
    if not isinstance(responses, pd.DataFrame) or not isinstance(clip_features, pd.DataFrame):
        raise MappingError("responses and clip_features must be pandas DataFrames")
    need = ["participant_id", "clip_id", *TARGET_KEYS]
    missing = [c for c in need if c not in responses.columns]
    if missing:
        raise MappingError(f"responses lack column(s) {missing}")
    if len(responses) == 0:
        raise MappingError("there are no responses to fit")
    for key in ("participant_id", "clip_id"):
        if responses[key].isna().any():
            row = int(np.flatnonzero(responses[key].isna().to_numpy())[0])
            raise MappingError(f"responses {_where(responses, row)}: {key} is missing")
    for key, (lo, hi) in RATING_RANGES.items():
        col = pd.to_numeric(responses[key], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(col) | (col != np.round(col)) | (col < lo) | (col > hi)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            value = responses[key].iloc[row]
            value = value.item() if hasattr(value, "item") else value
            raise MappingError(
                f"responses {_where(responses, row)}: {key} = {value!r} is not an integer "
                f"in {lo}..{hi}"
            )

    keys = check_feature_set(feature_set)
    feats = clip_features
    if "clip_id" in feats.columns:
        feats = feats.set_index("clip_id")
    missing = [k for k in keys if k not in feats.columns]
    if missing:
        raise MappingError(
            f"clip_features lack feature column(s) {missing} of feature_set {feature_set!r}"
            + (
                " (clips rendered before the extended set existed carry only the paper's ten; "
                "re-render them, or fit on feature_set 'paper')"
                if feature_set == "extended"
                else ""
            )
        )
    if feats.index.has_duplicates:
        dup = feats.index[feats.index.duplicated()].unique().tolist()[:5]
        raise MappingError(f"clip_features list clip(s) {dup} more than once")
    rated = pd.unique(responses["clip_id"])
    unknown = [c for c in rated if c not in feats.index]
    if unknown:
        raise MappingError(
            f"responses rate clip(s) {unknown[:5]} that have no features ({len(unknown)} in all)"
        )
    try:
        feats = feats.loc[rated, list(keys)].astype(float)
    except (TypeError, ValueError) as exc:
        raise MappingError(f"clip_features must be numeric: {exc}") from None
    return responses, feats


def _where(responses: pd.DataFrame, row: int) -> str:
    """'row 4' or 'row 4 (response_id 17)': the position, and the id a researcher can look up."""
    if "response_id" in responses.columns:
        rid = responses["response_id"].iloc[row]
        return f"row {row} (response_id {rid.item() if hasattr(rid, 'item') else rid})"
    return f"row {row}"


def _check_targets(y: np.ndarray) -> None:
    constant = [k for k, s in zip(TARGET_KEYS, y.std(axis=0), strict=True) if s == 0.0]
    if constant:
        raise MappingError(
            f"target(s) {constant} have the same rating in every response: a constant target "
            "has no relation to features to learn"
        )


def _check_size(name: str, p: int, n_responses: int, n_clips: int) -> None:
    # Features are per clip, so the design has at most n_clips distinct rows: p slopes and an
    # intercept need p + 1 of them, and leaving one clip out needs one more.
    if n_clips < p + 2 or n_responses < p + 2:
        raise MappingError(
            f"too few responses for the {name} map: {p} features need at least {p + 2} rated "
            f"clips and {p + 2} responses; got {n_clips} clips, {n_responses} responses"
        )


def _features_for(
    group: str,
    given: tuple[str, ...] | None,
    threshold: float | None,
    log10_alpha: np.ndarray,
    rows: list[int],
    aggregate: str,
    keys: tuple[str, ...],
) -> tuple[str, ...]:
    if given is not None:
        return given
    assert threshold is not None  # FitParams guarantees it
    chosen = select_features(log10_alpha[rows], keys, threshold=threshold, aggregate=aggregate)
    if not chosen:
        raise MappingError(
            f"no feature reaches {group}_threshold = {threshold} (log10 α); lower it or give "
            f"{group}_features"
        )
    return chosen


def fit_tdbm(
    responses: pd.DataFrame, clip_features: pd.DataFrame, params: FitParams | None = None
) -> Fit:
    """Fit the TDBM mapping (DESIGN §6) from survey responses.

    Parameters
    ----------
    responses : DataFrame of n rows
        ``participant_id``, ``clip_id``, ``aggressive`` ... ``timid`` (-3..3), ``following``
        ... ``far`` (-2..2), optionally ``response_id``.
    clip_features : DataFrame
        ``clip_id`` and the raw features of ``params.feature_set`` per clip (NaN where
        undefined).
    params : FitParams, optional
        Feature set, the maps' features or thresholds, bootstrap settings. Default: the paper's
        set and the paper's feature lists.

    Returns
    -------
    Fit
        ``model == "fit"``; ``id`` and ``created_at`` are left to whoever stores it.

    Raises
    ------
    MappingError
        Bad or missing columns, ratings out of range, unknown clips, constant targets or
        features, or too few responses/clips for the number of features.
    """
    # Every matrix here is n x (at most 11): BLAS threads cannot speed that up, and on a busy
    # machine their spin-waiting made a 2,000-response fit 100x slower. One thread, always.
    with threadpool_limits(limits=1, user_api="blas"):
        try:
            return _fit_tdbm(responses, clip_features, params or FitParams())
        except np.linalg.LinAlgError as exc:
            # The rank checks catch every singular design we know of; this is the backstop.
            raise MappingError(
                f"the responses give a numerically singular problem: {exc}"
            ) from None


def _fit_tdbm(responses: pd.DataFrame, clip_features: pd.DataFrame, params: FitParams) -> Fit:
    keys = check_feature_set(params.feature_set)
    responses, feats = validate_inputs(responses, clip_features, feature_set=params.feature_set)
    clip_ids = feats.index.to_numpy()
    clip_code = pd.Index(clip_ids).get_indexer(responses["clip_id"])
    raw_clip = feats.to_numpy(float)  # (n_clips, p) in the order of the set
    y = responses.loc[:, list(TARGET_KEYS)].to_numpy(float)  # (n, 10)
    n, n_clips = y.shape[0], raw_clip.shape[0]
    _check_targets(y)

    transforms = declared_transforms(keys) if params.transforms == "declared" else {}
    clip = SCALED_CLIP if params.transforms == "declared" else None
    scaling = percentile_scaling(raw_clip, keys, transforms=transforms)

    log10_alpha = _lasso_log10_alpha(raw_clip, keys, scaling, clip, clip_code, y)
    nb = len(BEHAVIOR_KEYS)
    b_feats, a_feats = _map_features(params, log10_alpha, keys)
    _check_size("behavior", len(b_feats), n, n_clips)
    _check_size("attention", len(a_feats), n, n_clips)

    def scaled(chosen: tuple[str, ...]) -> np.ndarray:
        cols = [keys.index(k) for k in chosen]
        return apply_scaling(raw_clip[:, cols], chosen, scaling, clip=clip)

    xb_clip, xa_clip = scaled(b_feats), scaled(a_feats)
    xb, xa = xb_clip[clip_code], xa_clip[clip_code]
    yb, ya = y[:, :nb], y[:, nb:]
    pca = behavior_pca(yb)
    pc1 = pca_scores(yb, pca)[:, :1]
    if params.method == "lasso_ols":
        maps = _ols_maps(xb, xa, yb, ya, pc1, clip_code, b_feats, a_feats)
    else:
        maps = _penalised_maps(params, xb_clip, xa_clip, yb, ya, pc1, clip_code)
    coef_b, coef_s, coef_a, loo, loco, penalty = maps

    # Integer codes (hash-based factorize): sorting 1e5 id strings would cost more than the fit.
    participants, participant_ids = pd.factorize(responses["participant_id"])
    n_participants = int(participant_ids.size)
    boot = None
    if params.n_boot > 0 and params.method == "lasso_ols":
        boot = _bootstrap(xb, yb, xa, ya, participants, params)

    return Fit(
        model="fit",
        feature_set=params.feature_set,
        scaled_clip=clip,
        rate_min_window_s=RATE_MIN_WINDOW_S if params.transforms == "declared" else None,
        scaling={k: scaling[k] for k in keys},
        behavior=LinearMap(b_feats, BEHAVIOR_KEYS, coef_b),
        attention=LinearMap(a_feats, ATTENTION_KEYS, coef_a),
        s_tdbm=LinearMap(b_feats, ("s_tdbm",), coef_s),
        explained_variance_ratio=pca.explained_variance_ratio,
        pc1_loadings={k: float(v) for k, v in zip(BEHAVIOR_KEYS, pca.components[0], strict=True)},
        pca_mean=pca.mean,
        pca_components=pca.components,
        lasso_log10_alpha=_lasso_payload(log10_alpha, keys),
        loocv_mae=None
        if loo is None
        else dict(zip(TARGET_KEYS, np.abs(loo).mean(axis=0).tolist(), strict=True)),
        loco_mae=dict(zip(TARGET_KEYS, np.abs(loco).mean(axis=0).tolist(), strict=True)),
        bootstrap=boot,
        reliability=_reliability(y, clip_code),
        params=params,
        n_responses=n,
        n_participants=n_participants,
        n_clips=n_clips,
        **_response_id_range(responses),
        notes={
            "nan_treatment": NAN_TREATMENT,
            "scaling": "p5/p95 over the rated clips, each clip once",
            **penalty,
        },
    )


def _lasso_log10_alpha(
    raw_clip: np.ndarray,
    keys: tuple[str, ...],
    scaling: dict[str, FeatureScaling],
    clip: tuple[float, float] | None,
    clip_code: np.ndarray,
    y: np.ndarray,
) -> np.ndarray:
    """log10 of each feature's Lasso convergence value per target, (targets, features); NaN
    for a feature that cannot be scaled."""
    n_clips = raw_clip.shape[0]
    # Lasso on every feature that can be scaled; the rest never enter (null in the payload).
    usable = [k for k in keys if np.isfinite(scaling[k].span) and scaling[k].span > 0]
    log10_alpha = np.full((len(TARGET_KEYS), len(keys)), np.nan)
    if usable:
        cols = [keys.index(k) for k in usable]
        x_clip = apply_scaling(raw_clip[:, cols], usable, scaling, clip=clip)
        counts = np.bincount(clip_code, minlength=n_clips).astype(float)
        y_sums = np.zeros((n_clips, y.shape[1]))
        np.add.at(y_sums, clip_code, y)
        with np.errstate(divide="ignore"):
            log10_alpha[:, cols] = np.log10(lasso_convergence_grouped(x_clip, counts, y_sums))
    return log10_alpha


def _map_features(
    params: FitParams, log10_alpha: np.ndarray, keys: tuple[str, ...]
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The behaviour and the attention map's features: given, or selected by threshold."""
    nb = len(BEHAVIOR_KEYS)
    b_feats = _features_for(
        "behavior",
        params.behavior_features,
        params.behavior_threshold,
        log10_alpha,
        list(range(nb)),
        params.selection_aggregate,
        keys,
    )
    a_feats = _features_for(
        "attention",
        params.attention_features,
        params.attention_threshold,
        log10_alpha,
        list(range(nb, len(TARGET_KEYS))),
        params.selection_aggregate,
        keys,
    )
    return b_feats, a_feats


def _lasso_payload(
    log10_alpha: np.ndarray, keys: tuple[str, ...]
) -> dict[str, dict[str, float | None]]:
    """The convergence values per target and feature, null where not finite."""
    return {
        t: {
            # A knot at α = 0 (enters only at the OLS end of the path) is -inf: null too.
            f: (None if not np.isfinite(log10_alpha[i, j]) else float(log10_alpha[i, j]))
            for j, f in enumerate(keys)
        }
        for i, t in enumerate(TARGET_KEYS)
    }


def _reliability(y: np.ndarray, clip_code: np.ndarray) -> dict[str, Any]:
    """Krippendorff's interval α per target over clips rated more than once."""
    alpha = krippendorff_alpha_interval(y, clip_code)
    return {
        "method": "krippendorff_alpha_interval",
        "alpha": {
            k: (None if np.isnan(a) else float(a)) for k, a in zip(TARGET_KEYS, alpha, strict=True)
        },
        "n_clips_pairable": int((np.bincount(clip_code) >= 2).sum()),
    }


def _response_id_range(responses: pd.DataFrame) -> dict[str, Any]:
    """The smallest and largest response id, null unless every response has one."""
    if "response_id" in responses.columns and responses["response_id"].notna().all():
        ids = responses["response_id"].to_numpy()
        return {"response_id_min": int(ids.min()), "response_id_max": int(ids.max())}
    return {"response_id_min": None, "response_id_max": None}


_Maps = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, dict[str, Any]]


def _ols_maps(
    xb: np.ndarray,
    xa: np.ndarray,
    yb: np.ndarray,
    ya: np.ndarray,
    pc1: np.ndarray,
    clip_code: np.ndarray,
    b_feats: tuple[str, ...],
    a_feats: tuple[str, ...],
) -> _Maps:
    """The paper's OLS maps: (behaviour, S_TDBM, attention coefficients, LOO, LOCO, notes)."""
    nb = yb.shape[1]
    # S_TDBM shares the behaviour design: one factorisation fits the six behaviours and PC1.
    fit_bs = ols(xb, np.hstack([yb, pc1]), names=list(b_feats))
    fit_a = ols(xa, ya, names=list(a_feats))
    loo = np.hstack([loocv_residuals(fit_bs)[:, :nb], loocv_residuals(fit_a)])
    loco = np.hstack(
        [
            grouped_cv_residuals(xb, fit_bs, clip_code)[:, :nb],
            grouped_cv_residuals(xa, fit_a, clip_code),
        ]
    )
    return fit_bs.coef[:nb], fit_bs.coef[nb:], fit_a.coef, loo, loco, {}


def _penalised_maps(
    params: FitParams,
    xb_clip: np.ndarray,
    xa_clip: np.ndarray,
    yb: np.ndarray,
    ya: np.ndarray,
    pc1: np.ndarray,
    clip_code: np.ndarray,
) -> _Maps:
    """Ridge or elastic-net maps, one penalty search per map (:mod:`.penalised`)."""
    fits = {
        name: fit_penalised(params.method, x, y, clip_code, seed=params.seed)
        for name, x, y in (
            ("behavior", xb_clip, yb),
            ("s_tdbm", xb_clip, pc1),
            ("attention", xa_clip, ya),
        )
    }
    b, s, a = fits["behavior"], fits["s_tdbm"], fits["attention"]
    loo = None if b.loo is None or a.loo is None else np.hstack([b.loo, a.loo])
    notes = {
        "penalty": {name: f.penalty for name, f in fits.items()},
        "bootstrap": "not computed for penalised maps (a percentile bootstrap of shrunk "
        "coefficients at a fixed penalty does not give their sampling intervals)",
    }
    return b.coef, s.coef, a.coef, loo, np.hstack([b.loco, a.loco]), notes


def _bootstrap(
    xb: np.ndarray,
    yb: np.ndarray,
    xa: np.ndarray,
    ya: np.ndarray,
    participants: np.ndarray,
    params: FitParams,
) -> BootstrapSummary:
    stats = participant_stats(add_intercept(xb), yb, add_intercept(xa), ya, participants)
    est = bootstrap_estimates(stats, params.n_boot, params.seed)
    lo_b, hi_b = percentile_interval(est.behavior, params.level)
    lo_a, hi_a = percentile_interval(est.attention, params.level)
    lo_s, hi_s = percentile_interval(est.s_tdbm, params.level)
    lo_e, hi_e = percentile_interval(est.evr, params.level)
    return BootstrapSummary(
        n_boot=params.n_boot,
        seed=params.seed,
        level=params.level,
        n_failed=int(est.failed.sum()),
        behavior_low=lo_b,
        behavior_high=hi_b,
        attention_low=lo_a,
        attention_high=hi_a,
        s_tdbm_low=lo_s,
        s_tdbm_high=hi_s,
        evr_low=lo_e,
        evr_high=hi_e,
    )
