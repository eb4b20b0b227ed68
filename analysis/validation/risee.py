"""``tdbm validate risee``: do trajectory features predict the risk people perceived?

An external check of the mapping on real ratings: RISEE's mean perceived risk per scenario
(``sub_avg``, 1-5, from the ego's first-person view; Wu, Chen, Wang, Chen, Meng, Shen, ITSC
2025, doi 10.1109/ITSC60802.2025.11423845; CC BY 4.0), predicted out of sample from the ego's
and the most interacting actor's features (docs/validation.md).

Models, each evaluated by the same grouped cross-validation (:mod:`.cv`, :mod:`.groups`):

* ``paper``: the paper's ten features of both vehicles, Lasso selection + OLS;
* ``extended``: the extended set of both vehicles, the same method;
* ``ttc``: the authors' minimum TTC (the file's, capped at 20 s like ours), on a log scale;
* ``dnda``: the authors' DNDA indicator;
* ``zero_shot``: ``-S_TDBM`` of the most interacting actor by ``paper-2018`` with its scaling
  rebased on the training scenarios' features (no rating is used to make the score; each fold
  only calibrates a line from it to the rating scale); ``zero_shot_ego`` the same for the ego;
* ``headway4`` (exploratory, :data:`HEADWAY4`): OLS on the ego's four plain headway, TTC, gap
  and distance features;
* ``perceived_ridge``, the pre-registered primary model (:data:`PRIMARY`, docs/validation.md):
  the extended set of both vehicles, each feature through its declared transform
  (:data:`analysis.keys.FEATURE_TRANSFORMS`), scaled values clipped, ridge with its penalty
  chosen by the inner grouped cross-validation.

Everything is computed from the files: nothing is tuned on the test folds.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.features import TTC_CAP_S
from analysis.keys import FEATURE_SETS
from analysis.validation.cv import (
    cluster_bootstrap,
    lasso_ols_oof,
    linear_oof,
    metrics,
    ols_oof,
    outer_folds,
)
from analysis.validation.groups import same_vehicle_pairs, scenario_groups, track_signatures
from analysis.validation.scenarios import ROLES, read_ratings, read_scenarios, scenario_table

__all__ = [
    "BASELINES",
    "MODELS",
    "PRIMARY",
    "PRIMARY_MODEL",
    "TARGET_R",
    "ValidationResult",
    "ValidationSettings",
    "validate_risee",
]

#: The pre-registered primary model (docs/validation.md, "Pre-registered primary model"),
#: fixed before it was first run on RISEE.
PRIMARY_MODEL = "perceived_ridge"
PRIMARY: dict[str, str] = {"feature_set": "extended", "transforms": "declared", "method": "ridge"}
MODELS = (
    "paper",
    "extended",
    "ttc",
    "dnda",
    "zero_shot",
    "zero_shot_ego",
    "headway4",
    PRIMARY_MODEL,
)
BASELINES = ("ttc", "dnda")
#: The four "plain headway / TTC / gap / distance" features the project's brief reports reaching
#: r ≈ 0.72, named there before this validation ran; fitted by OLS with no selection. An
#: exploratory model: its features were not chosen out of sample, so it is not the method.
HEADWAY4 = ("ego_thw_min", "ego_ttc_min", "ego_s_front_min", "ego_d_nei_min")
#: The project's target for the extended model's out-of-fold r (it must beat both baselines too).
TARGET_R = 0.72
#: The primary model must be above DNDA in at least this share of bootstrap replicates' complement.
TARGET_P_LE_0 = 0.10

CITATION = (
    'Wu, X., Chen, J., Wang, P., Chen, S., Meng, H., Shen, Y., "RISEE: A Highly Interactive '
    "Naturalistic Driving Trajectories Dataset with Human Subjective Risk Perception and "
    'Eye-Tracking Information," IEEE ITSC 2025, pp. 2315-2322, doi '
    "10.1109/ITSC60802.2025.11423845 (CC BY 4.0)"
)


@dataclass(frozen=True)
class ValidationSettings:
    """Settings of the validation (all stated in the report).

    Attributes
    ----------
    n_splits, inner_splits : int
        Outer grouped folds and the inner grouped folds that choose the Lasso penalty.
    n_boot : int
        Group-bootstrap replicates of the intervals.
    seed : int
        Seed of the bootstrap (the folds are deterministic).
    weighted : bool
        Weight the fits by each scenario's number of raters.
    method : {"lasso_ols", "ridge", "elastic_net"}
        Method of the ``paper`` and ``extended`` models (the primary model's is fixed).
    """

    n_splits: int = 10
    inner_splits: int = 5
    n_boot: int = 2000
    seed: int = 0
    weighted: bool = True
    method: str = "lasso_ols"

    def __post_init__(self) -> None:
        from analysis.mapping.record import METHODS

        if self.method not in METHODS:
            raise InputError(f"method must be one of {list(METHODS)}; got {self.method!r}")


@dataclass
class ValidationResult:
    """The report (JSON-ready), the out-of-fold predictions and the scenario table."""

    report: dict[str, Any]
    predictions: pd.DataFrame
    table: pd.DataFrame
    pairs: pd.DataFrame
    extras: dict[str, Any] = field(default_factory=dict)


def _columns(feature_set: str) -> list[str]:
    return [f"{role}_{k}" for role in ROLES for k in FEATURE_SETS[feature_set]]


def _zero_shot(
    table: pd.DataFrame, role: str, folds: list[tuple[np.ndarray, np.ndarray]]
) -> np.ndarray:
    """``-S_TDBM`` of ``role``'s vehicle by paper-2018, rebased on each fold's training rows.

    The two integral features are rescaled to the model's 15-s reference window, as the one
    scoring path does (:func:`analysis.navigation.scores.scores_from_histories`).
    """
    from analysis.mapping import paper_2018, predict, rebase
    from analysis.navigation.scores import INTEGRAL_FEATURES, REFERENCE_WINDOW_S

    keys = FEATURE_SETS["paper"]
    feats = table[[f"{role}_{k}" for k in keys]].copy()
    feats.columns = list(keys)
    for k in INTEGRAL_FEATURES:
        feats[k] = feats[k] * REFERENCE_WINDOW_S / table[f"{role}_duration_s"]
    score = np.full(len(table), np.nan)
    for train, test in folds:
        fit = rebase(paper_2018(), feats.iloc[train], source="RISEE training scenarios")
        score[test] = -predict(fit, feats.iloc[test]).s_tdbm
    return score


def validate_risee(
    data_dir: str | Path,
    *,
    scenarios: Iterable[int] | None = None,
    settings: ValidationSettings | None = None,
) -> ValidationResult:
    """Run the whole validation on RISEE (or on some of its scenarios).

    Parameters
    ----------
    data_dir : path
        The RISEE folder: ``trajectories/``, ``map.xodr``, ``ratings.csv``.
    scenarios : iterable of int, optional
        A subset of scenario numbers (tests use a few); all by default.
    settings : ValidationSettings, optional
    """
    settings = settings or ValidationSettings()
    table, pairs = _scenario_table(data_dir, scenarios)
    y = table["sub_avg"].to_numpy(float)
    w = table["n_raters"].to_numpy(float) if settings.weighted else np.ones(len(table))
    g = table["group"].to_numpy()
    folds = outer_folds(g, settings.n_splits)
    problem = _Problem(table=table, y=y, w=w, g=g, folds=folds)
    oof = _OutOfFold.run(problem, settings)
    preds = oof.preds
    pairs_to_compare = [(m, b) for m in MODELS if m not in BASELINES for b in BASELINES]
    pairs_to_compare.append(("extended", "paper"))
    intervals, differences = cluster_bootstrap(
        y, preds, g, pairs=pairs_to_compare, n_boot=settings.n_boot, seed=settings.seed
    )
    models = oof.model_entries(y, intervals, n_folds=len(folds))
    sensitivity = _sensitivity(problem, settings)
    target, primary_target = _targets(models, differences)
    report = {
        "data": {
            "source": str(data_dir),
            "citation": CITATION,
            "n_scenarios": len(table),
            "n_groups": int(table["group"].nunique()),
            "largest_group": int(table["group"].value_counts().max()),
            "n_same_vehicle_pairs": len(pairs),
            "scenarios_without_actor": int(table["mia_id"].isna().sum()),
            "target": "sub_avg: mean perceived risk of the scenario (1-5), from the ego's seat",
        },
        "settings": {
            "n_splits": len(folds),
            "inner_splits": settings.inner_splits,
            "n_boot": settings.n_boot,
            "seed": settings.seed,
            "weights": "n_raters" if settings.weighted else "none",
            "folds": "GroupKFold over scenarios sharing a physical vehicle",
            "ttc_cap_s": TTC_CAP_S,
            "method": settings.method,
        },
        "primary_model": PRIMARY_MODEL,
        "models": models,
        "differences": differences,
        "target": target,
        "primary_target": primary_target,
        "sensitivity_pearson_r": sensitivity,
    }
    predictions = pd.DataFrame(
        {"scenario": table.index, "group": table["group"].to_numpy(), "observed": y}
    )
    for name in MODELS:
        predictions[name] = preds[name]
    return ValidationResult(report=report, predictions=predictions, table=table, pairs=pairs)


def _scenario_table(
    data_dir: str | Path, scenarios: Iterable[int] | None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One row per scenario (features, ratings and its ``group`` of scenarios sharing a
    vehicle), and the same-vehicle pairs the groups come from."""
    ratings = read_ratings(data_dir)
    tracks = read_scenarios(data_dir, scenarios)
    missing = [s for s in tracks if s not in ratings.index]
    if missing:
        raise InputError(f"ratings.csv has no row for scenario(s) {missing[:5]}")
    table = scenario_table(tracks).join(ratings, how="left")
    pairs = same_vehicle_pairs(track_signatures(tracks))
    table["group"] = scenario_groups(list(table.index), pairs)
    return table, pairs


@dataclass(frozen=True)
class _Problem:
    """The scenario table, target ``y``, weights ``w``, groups ``g`` and outer folds."""

    table: pd.DataFrame
    y: np.ndarray
    w: np.ndarray
    g: np.ndarray
    folds: list[tuple[np.ndarray, np.ndarray]]


@dataclass
class _OutOfFold:
    """Every model's out-of-fold predictions, and what the selecting models chose per fold."""

    preds: dict[str, np.ndarray]
    selections: dict[str, list[tuple[str, ...]]]
    primary_alphas: list[float]
    raw_scores: dict[str, np.ndarray]

    @classmethod
    def run(cls, problem: _Problem, settings: ValidationSettings) -> _OutOfFold:
        table, y, w, g, folds = problem.table, problem.y, problem.w, problem.g, problem.folds
        preds: dict[str, np.ndarray] = {}
        selections: dict[str, list[tuple[str, ...]]] = {}
        for name in ("paper", "extended"):
            preds[name], fits = lasso_ols_oof(
                table[_columns(name)],
                y,
                w,
                g,
                folds,
                inner_splits=settings.inner_splits,
                seed=settings.seed,
                method=settings.method,
            )
            selections[name] = [f.selected for f in fits]
        preds[PRIMARY_MODEL], fits = lasso_ols_oof(
            table[_columns(PRIMARY["feature_set"])],
            y,
            w,
            g,
            folds,
            inner_splits=settings.inner_splits,
            seed=settings.seed,
            method=PRIMARY["method"],
            transformed=PRIMARY["transforms"] == "declared",
        )
        primary_alphas = [f.alpha for f in fits]
        log_ttc = np.log(np.minimum(table["ttc_s"].to_numpy(float), TTC_CAP_S))
        preds["ttc"] = linear_oof(log_ttc, y, w, folds)
        preds["dnda"] = linear_oof(table["dnda"].to_numpy(float), y, w, folds)
        preds["headway4"] = ols_oof(table[list(HEADWAY4)], y, w, folds)
        raw_scores = {role: _zero_shot(table, role, folds) for role in ROLES}
        preds["zero_shot"] = linear_oof(raw_scores["mia"], y, w, folds)
        preds["zero_shot_ego"] = linear_oof(raw_scores["ego"], y, w, folds)
        return cls(preds, selections, primary_alphas, raw_scores)

    def model_entries(
        self, y: np.ndarray, intervals: Mapping[str, Any], *, n_folds: int
    ) -> dict[str, Any]:
        """The report's entry of every model: metrics, interval, selections, notes."""
        models: dict[str, Any] = {}
        for name in MODELS:
            entry: dict[str, Any] = metrics(y, self.preds[name])
            entry["pearson_r_ci95"] = list(intervals[name])
            if name in self.selections:
                chosen = self.selections[name]
                counts = pd.Series([f for sel in chosen for f in sel]).value_counts()
                entry["selected_features"] = {
                    k: round(int(v) / n_folds, 3) for k, v in counts.items()
                }
                entry["n_selected_per_fold"] = [len(s) for s in chosen]
            models[name] = entry
        models[PRIMARY_MODEL].update(
            {**PRIMARY, "penalty_alpha_per_fold": self.primary_alphas, "pre_registered": True}
        )
        models["headway4"]["features"] = list(HEADWAY4)
        models["headway4"]["note"] = (
            "exploratory: the four plain headway, TTC, gap and distance features; OLS refitted "
            "per fold, no selection. Not chosen out of sample, so not the method's result"
        )
        for name, role in (("zero_shot", "mia"), ("zero_shot_ego", "ego")):
            raw = metrics(y, _finite(self.raw_scores[role]))
            models[name]["raw_pearson_r"] = raw["pearson_r"]
        return models


def _sensitivity(problem: _Problem, settings: ValidationSettings) -> dict[str, dict[str, float]]:
    """r of the paper and extended models with unweighted fits, and with folds that ignore
    the shared vehicles (optimistic: a vehicle can be in training and test). Stated, never
    used to choose."""
    table, y, w, g, folds = problem.table, problem.y, problem.w, problem.g, problem.folds
    sensitivity: dict[str, dict[str, float]] = {"unweighted": {}, "ungrouped_folds": {}}
    own = np.arange(len(table))
    loose = outer_folds(own, settings.n_splits)
    for name in ("paper", "extended"):
        cols = table[_columns(name)]
        p_u, _ = lasso_ols_oof(cols, y, np.ones(len(y)), g, folds, seed=settings.seed)
        p_l, _ = lasso_ols_oof(cols, y, w, own, loose, seed=settings.seed)
        sensitivity["unweighted"][name] = metrics(y, p_u)["pearson_r"]
        sensitivity["ungrouped_folds"][name] = metrics(y, p_l)["pearson_r"]
    return sensitivity


def _targets(
    models: dict[str, Any], differences: dict[str, dict[str, float]]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The extended model's earlier target, and the primary model's pre-registered one."""
    ext = models["extended"]
    target: dict[str, Any] = {
        "pearson_r": TARGET_R,
        "extended_r": ext["pearson_r"],
        "met_r": bool(ext["pearson_r"] >= TARGET_R),
        "beats_baselines": {
            b: bool(differences[f"extended - {b}"]["estimate"] > 0) for b in BASELINES
        },
    }
    target["met"] = bool(target["met_r"] and all(target["beats_baselines"].values()))
    versus_dnda = differences[f"{PRIMARY_MODEL} - dnda"]
    primary: dict[str, Any] = {
        "model": PRIMARY_MODEL,
        "pearson_r": TARGET_R,
        "primary_r": models[PRIMARY_MODEL]["pearson_r"],
        "met_r": bool(models[PRIMARY_MODEL]["pearson_r"] >= TARGET_R),
        "p_le_0_vs_dnda": versus_dnda["p_le_0"],
        "max_p_le_0": TARGET_P_LE_0,
    }
    primary["met_dnda"] = bool(
        versus_dnda["estimate"] > 0 and versus_dnda["p_le_0"] <= TARGET_P_LE_0
    )
    primary["met"] = bool(primary["met_r"] and primary["met_dnda"])
    return target, primary


def _finite(score: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(score), score, np.nanmedian(score))
