"""The fit record: what a TDBM mapping is, and its JSON form (DESIGN §10).

A :class:`Fit` holds everything a fitted (or published) mapping needs to be applied and judged:
the feature scaling, the linear maps for behaviours, attention and ``S_TDBM``, the Lasso
convergence values, the cross-validated errors, the PCA summary, bootstrap intervals and
inter-rater reliability. :meth:`Fit.to_dict` gives exactly the §10 payload (plus extra fields);
:meth:`Fit.from_dict` reads it back. The JSON schema ``fit.schema.json`` beside this file
describes the payload; the REST tests validate against it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, DEFAULT_FEATURE_SET, FEATURE_SETS
from analysis.mapping.errors import MappingError
from analysis.mapping.scaling import FeatureScaling

__all__ = [
    "METHODS",
    "PAPER_ATTENTION_FEATURES",
    "check_feature_set",
    "PAPER_BEHAVIOR_FEATURES",
    "SCHEMA_VERSION",
    "TARGET_KEYS",
    "BootstrapSummary",
    "Fit",
    "FitParams",
    "LinearMap",
]

SCHEMA_VERSION = 1

#: Every rated quantity, b0..b9: the Lasso and cross-validation targets.
TARGET_KEYS: tuple[str, ...] = BEHAVIOR_KEYS + ATTENTION_KEYS

#: Paper §IV-C: the behaviour set chosen from Fig. 4 and used in eqs. 6 and 8.
PAPER_BEHAVIOR_FEATURES: tuple[str, ...] = ("s_center", "v_nei", "s_front", "v_avg", "j_l")
#: Mapping methods (docs/mapping.md, "Methods"): the paper's Lasso selection + OLS, and ridge
#: and elastic net on the same features with their penalty chosen by inner grouped CV.
METHODS: tuple[str, ...] = ("lasso_ols", "ridge", "elastic_net")
#: Feature transforms of a fit: each key's declared one, or every key linear (the old scaling).
TRANSFORM_CHOICES: tuple[str, ...] = ("declared", "linear")

#: Paper §IV-C: the attention set used in eq. 7.
PAPER_ATTENTION_FEATURES: tuple[str, ...] = ("s_center", "v_nei", "v_avg")


def check_feature_set(feature_set: object) -> tuple[str, ...]:
    """The keys of a named feature set; :class:`MappingError` naming the choices otherwise."""
    if not isinstance(feature_set, str) or feature_set not in FEATURE_SETS:
        raise MappingError(
            f"feature_set must be one of {sorted(FEATURE_SETS)}; got {feature_set!r}"
        )
    return FEATURE_SETS[feature_set]


def _check_feature_list(
    name: str, features: Sequence[str] | None, feature_set: str = DEFAULT_FEATURE_SET
) -> tuple[str, ...] | None:
    if features is None:
        return None
    keys = check_feature_set(feature_set)
    feats = tuple(features)
    unknown = [f for f in feats if f not in keys]
    if unknown:
        hint = (
            " (extended features need feature_set 'extended')"
            if set(unknown) <= set(FEATURE_SETS["extended"])
            else ""
        )
        raise MappingError(
            f"{name}: unknown feature(s) {unknown} for feature_set {feature_set!r}{hint}; "
            f"expected keys of {keys}"
        )
    if len(set(feats)) != len(feats):
        raise MappingError(f"{name}: features repeat: {list(feats)}")
    if not feats:
        raise MappingError(f"{name}: needs at least one feature")
    return feats


@dataclass(frozen=True)
class FitParams:
    """Settings of one fit (stored with it).

    Attributes
    ----------
    feature_set : {"paper", "extended"}
        The named feature set (:data:`analysis.keys.FEATURE_SETS`): the features that are
        scaled, whose Lasso convergence is reported, and from which the maps may be chosen.
    behavior_features, attention_features : tuple of str or None
        Feature sets of the behaviour (and ``S_TDBM``) and attention maps. ``None`` selects them
        from the Lasso convergence values with the matching threshold. Default: the paper's sets.
    behavior_threshold, attention_threshold : float or None
        Selection threshold on log10 α: a feature joins the set when its largest convergence
        value over the group's targets (``selection_aggregate``) is at least this.
    selection_aggregate : {"max", "median", "min"}
        How the group's targets are combined per feature before thresholding: ``"max"`` keeps a
        feature any target needs (the paper's reading of a common α per group).
    n_boot : int
        Bootstrap replicates (participants resampled with replacement); 0 disables.
    seed : int
        Seed of the bootstrap's random generator.
    level : float
        Coverage of the bootstrap percentile intervals, in (0, 1).
    method : {"lasso_ols", "ridge", "elastic_net"}
        How the maps are fitted on their features: OLS (the paper's), or ridge or elastic net
        with the penalty chosen by an inner cross-validation grouped by clip.
    transforms : {"declared", "linear"}
        ``declared``: each feature's transform (:data:`analysis.keys.FEATURE_TRANSFORMS`)
        before the scaling, and scaled values clipped to
        :data:`analysis.mapping.scaling.SCALED_CLIP`; ``linear``: neither (fits made before
        transforms existed load as this).
    """

    behavior_features: tuple[str, ...] | None = PAPER_BEHAVIOR_FEATURES
    attention_features: tuple[str, ...] | None = PAPER_ATTENTION_FEATURES
    behavior_threshold: float | None = None
    attention_threshold: float | None = None
    selection_aggregate: str = "max"
    n_boot: int = 200
    seed: int = 0
    level: float = 0.95
    feature_set: str = DEFAULT_FEATURE_SET
    method: str = "lasso_ols"
    transforms: str = "declared"

    def __post_init__(self) -> None:
        check_feature_set(self.feature_set)
        if self.method not in METHODS:
            raise MappingError(f"method must be one of {list(METHODS)}; got {self.method!r}")
        if self.transforms not in TRANSFORM_CHOICES:
            raise MappingError(
                f"transforms must be one of {list(TRANSFORM_CHOICES)}; got {self.transforms!r}"
            )
        object.__setattr__(
            self,
            "behavior_features",
            _check_feature_list("behavior_features", self.behavior_features, self.feature_set),
        )
        object.__setattr__(
            self,
            "attention_features",
            _check_feature_list("attention_features", self.attention_features, self.feature_set),
        )
        if self.behavior_features is None and self.behavior_threshold is None:
            raise MappingError("behavior_features is null, so behavior_threshold must be given")
        if self.attention_features is None and self.attention_threshold is None:
            raise MappingError("attention_features is null, so attention_threshold must be given")
        if self.selection_aggregate not in ("max", "median", "min"):
            raise MappingError(
                f"selection_aggregate must be 'max', 'median' or 'min'; "
                f"got {self.selection_aggregate!r}"
            )
        if not isinstance(self.n_boot, int) or self.n_boot < 0:
            raise MappingError(f"n_boot must be an integer >= 0; got {self.n_boot!r}")
        if not 0.0 < self.level < 1.0:
            raise MappingError(f"level must be in (0, 1); got {self.level!r}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "behavior_features": _list_or_none(self.behavior_features),
            "attention_features": _list_or_none(self.attention_features),
            "behavior_threshold": self.behavior_threshold,
            "attention_threshold": self.attention_threshold,
            "selection_aggregate": self.selection_aggregate,
            "n_boot": self.n_boot,
            "seed": self.seed,
            "level": self.level,
            "feature_set": self.feature_set,
            "method": self.method,
            "transforms": self.transforms,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, stored: bool = False) -> FitParams:
        """Parameters from a request (``stored=False``) or from a stored fit (``True``: a fit
        made before methods and transforms existed was Lasso + OLS on linear features)."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise MappingError(
                f"unknown fit parameter(s) {unknown}; expected some of {sorted(known)}"
            )
        kwargs = dict(data)
        if stored:
            kwargs.setdefault("method", "lasso_ols")
            kwargs.setdefault("transforms", "linear")
        for name in ("behavior_features", "attention_features"):
            if name in kwargs and kwargs[name] is not None:
                if isinstance(kwargs[name], str) or not isinstance(kwargs[name], Sequence):
                    raise MappingError(f"{name} must be a list of feature keys")
                kwargs[name] = tuple(kwargs[name])
        return cls(**kwargs)


@dataclass(frozen=True)
class LinearMap:
    """Affine map from scaled features to targets.

    Attributes
    ----------
    features : tuple of str, length p
        Scaled input features, in column order.
    targets : tuple of str, length t
        Output quantities, in row order.
    matrix : ndarray of shape (t, p + 1)
        Row ``i`` holds the p slopes of target ``i`` then its intercept (paper eqs. 6-8 layout).
    """

    features: tuple[str, ...]
    targets: tuple[str, ...]
    matrix: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=float)
        if m.shape != (len(self.targets), len(self.features) + 1):
            raise MappingError(
                f"coefficient matrix must have shape ({len(self.targets)}, "
                f"{len(self.features) + 1}); got {m.shape}"
            )
        object.__setattr__(self, "matrix", m)

    @property
    def slopes(self) -> np.ndarray:
        """ndarray of shape (t, p)."""
        return self.matrix[:, :-1]

    @property
    def intercepts(self) -> np.ndarray:
        """ndarray of shape (t,)."""
        return self.matrix[:, -1]

    def apply(self, scaled: np.ndarray) -> np.ndarray:
        """Targets for scaled features of shape (n, p); returns shape (n, t)."""
        return scaled @ self.slopes.T + self.intercepts[None, :]

    def coefficients(self) -> dict[str, list[float]]:
        return {
            t: [float(v) for v in row] for t, row in zip(self.targets, self.matrix, strict=True)
        }

    @classmethod
    def from_coefficients(
        cls,
        features: Sequence[str],
        coefficients: Mapping[str, Sequence[float]],
        targets: Sequence[str],
        *,
        where: str,
    ) -> LinearMap:
        missing = [t for t in targets if t not in coefficients]
        if missing:
            raise MappingError(f"{where}: coefficients lack target(s) {missing}")
        rows = []
        for t in targets:
            row = list(coefficients[t])
            if len(row) != len(features) + 1:
                raise MappingError(
                    f"{where}.{t}: expected {len(features)} slopes and an intercept; "
                    f"got {len(row)} numbers"
                )
            rows.append(row)
        return cls(tuple(features), tuple(targets), np.array(rows, dtype=float))


@dataclass(frozen=True)
class BootstrapSummary:
    """Percentile intervals from resampling participants.

    Attributes
    ----------
    n_boot, seed : int
        Replicates drawn and the generator's seed.
    level : float
        Coverage of each interval.
    n_failed : int
        Replicates dropped because their design matrix was singular.
    behavior_low, behavior_high : ndarray of shape (6, p_b + 1)
    attention_low, attention_high : ndarray of shape (4, p_a + 1)
    s_tdbm_low, s_tdbm_high : ndarray of shape (1, p_b + 1)
    evr_low, evr_high : ndarray of shape (6,)
        Bounds of the PCA explained-variance ratios.
    """

    n_boot: int
    seed: int
    level: float
    n_failed: int
    behavior_low: np.ndarray
    behavior_high: np.ndarray
    attention_low: np.ndarray
    attention_high: np.ndarray
    s_tdbm_low: np.ndarray
    s_tdbm_high: np.ndarray
    evr_low: np.ndarray
    evr_high: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        def block(keys: Sequence[str], low: np.ndarray, high: np.ndarray) -> dict[str, Any]:
            return {
                k: {"low": _floats(lo), "high": _floats(hi)}
                for k, lo, hi in zip(keys, low, high, strict=True)
            }

        return {
            "unit": "participant",
            "n_boot": self.n_boot,
            "seed": self.seed,
            "level": self.level,
            "n_failed": self.n_failed,
            "behavior": block(BEHAVIOR_KEYS, self.behavior_low, self.behavior_high),
            "attention": block(ATTENTION_KEYS, self.attention_low, self.attention_high),
            "s_tdbm": {"low": _floats(self.s_tdbm_low[0]), "high": _floats(self.s_tdbm_high[0])},
            "explained_variance_ratio": {
                "low": _floats(self.evr_low),
                "high": _floats(self.evr_high),
            },
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BootstrapSummary:
        def block(part: Mapping[str, Any], keys: Sequence[str], side: str) -> np.ndarray:
            return np.array([_arr(part[k][side]) for k in keys])

        try:
            return cls(
                n_boot=int(data["n_boot"]),
                seed=int(data["seed"]),
                level=float(data["level"]),
                n_failed=int(data["n_failed"]),
                behavior_low=block(data["behavior"], BEHAVIOR_KEYS, "low"),
                behavior_high=block(data["behavior"], BEHAVIOR_KEYS, "high"),
                attention_low=block(data["attention"], ATTENTION_KEYS, "low"),
                attention_high=block(data["attention"], ATTENTION_KEYS, "high"),
                s_tdbm_low=_arr(data["s_tdbm"]["low"])[None, :],
                s_tdbm_high=_arr(data["s_tdbm"]["high"])[None, :],
                evr_low=_arr(data["explained_variance_ratio"]["low"]),
                evr_high=_arr(data["explained_variance_ratio"]["high"]),
            )
        except (KeyError, TypeError) as exc:
            raise MappingError(f"bootstrap: malformed field {exc}") from None


@dataclass
class Fit:
    """A TDBM mapping, fitted from responses or published (``model == "paper-2018"``).

    Every coefficient applies to features scaled with ``scaling``; see :mod:`.scaling` for the
    scaling and the NaN treatment. Optional parts are ``None`` where the source does not give
    them (the paper publishes no Lasso values, PC1 loadings, bootstrap or reliability).
    ``feature_set`` names the set the fit was made on (``paper-2018`` is on ``paper``).
    """

    model: str
    scaling: dict[str, FeatureScaling]
    behavior: LinearMap
    attention: LinearMap
    s_tdbm: LinearMap
    explained_variance_ratio: np.ndarray | None = None
    pc1_loadings: dict[str, float] | None = None
    #: Mean rating (6,) and all component rows (6, 6) of the PCA, to project new ratings.
    pca_mean: np.ndarray | None = None
    pca_components: np.ndarray | None = None
    lasso_log10_alpha: dict[str, dict[str, float | None]] | None = None
    loocv_mae: dict[str, float] | None = None
    loco_mae: dict[str, float] | None = None
    bootstrap: BootstrapSummary | None = None
    reliability: dict[str, Any] | None = None
    params: FitParams | None = None
    id: int | None = None
    created_at: str | None = None
    n_responses: int | None = None
    n_participants: int | None = None
    n_clips: int | None = None
    response_id_min: int | None = None
    response_id_max: int | None = None
    figures: list[str] = field(default_factory=list)
    notes: dict[str, Any] = field(default_factory=dict)
    feature_set: str = DEFAULT_FEATURE_SET
    #: Range the scaled features are clipped to before the maps; None: not clipped.
    scaled_clip: tuple[float, float] | None = None
    #: Count rates of shorter windows are shrunk toward the median [s]; None: never.
    rate_min_window_s: float | None = None

    def __post_init__(self) -> None:
        keys = check_feature_set(self.feature_set)
        if self.scaled_clip is not None:
            lo, hi = (float(v) for v in self.scaled_clip)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise MappingError(
                    f"scaled_clip must be [low, high] with low < high; got {list(self.scaled_clip)}"
                )
            self.scaled_clip = (lo, hi)
        if self.rate_min_window_s is not None:
            t = self.rate_min_window_s
            if (
                isinstance(t, bool)
                or not isinstance(t, int | float)
                or not np.isfinite(t)
                or t <= 0
            ):
                raise MappingError(f"rate_min_window_s must be a number > 0 [s] or null; got {t!r}")
            self.rate_min_window_s = float(t)
        for linear in (self.behavior, self.attention, self.s_tdbm):
            outside = [f for f in linear.features if f not in keys]
            if outside:
                raise MappingError(
                    f"model {self.model!r}: feature(s) {outside} are not in its feature_set "
                    f"{self.feature_set!r}"
                )

    @property
    def feature_keys(self) -> tuple[str, ...]:
        """The keys of the fit's feature set, in set order."""
        return FEATURE_SETS[self.feature_set]

    @property
    def used_features(self) -> tuple[str, ...]:
        """Features any of the three maps needs, in the order of the fit's feature set."""
        used = (
            set(self.behavior.features) | set(self.attention.features) | set(self.s_tdbm.features)
        )
        return tuple(k for k in self.feature_keys if k in used)

    def to_dict(self) -> dict[str, Any]:
        """The DESIGN §10 fit payload (JSON-ready: floats, lists, ``None`` for NaN)."""
        return {
            "schema_version": SCHEMA_VERSION,
            "model": self.model,
            "feature_set": self.feature_set,
            "id": self.id,
            "created_at": self.created_at,
            "n_responses": self.n_responses,
            "n_participants": self.n_participants,
            "n_clips": self.n_clips,
            "response_id_min": self.response_id_min,
            "response_id_max": self.response_id_max,
            "scaling": {k: s.to_dict() for k, s in self.scaling.items()},
            "transforms": {k: s.transform for k, s in self.scaling.items()},
            "scaled_clip": None if self.scaled_clip is None else list(self.scaled_clip),
            "rate_min_window_s": self.rate_min_window_s,
            "lasso_log10_alpha": self.lasso_log10_alpha,
            "behavior": {
                "features": list(self.behavior.features),
                "coefficients": self.behavior.coefficients(),
            },
            "attention": {
                "features": list(self.attention.features),
                "coefficients": self.attention.coefficients(),
            },
            "loocv_mae": self.loocv_mae,
            "loco_mae": self.loco_mae,
            "pca": {
                "explained_variance_ratio": None
                if self.explained_variance_ratio is None
                else _floats(self.explained_variance_ratio),
                "pc1_loadings": self.pc1_loadings,
                "mean": None if self.pca_mean is None else _floats(self.pca_mean),
                "components": None
                if self.pca_components is None
                else [_floats(row) for row in self.pca_components],
            },
            "s_tdbm": {
                "features": list(self.s_tdbm.features),
                "coefficients": _floats(self.s_tdbm.matrix[0]),
            },
            "bootstrap": None if self.bootstrap is None else self.bootstrap.to_dict(),
            "reliability": self.reliability,
            "params": None if self.params is None else self.params.to_dict(),
            "figures": list(self.figures),
            "notes": self.notes,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Fit:
        """Read a §10 payload back (inverse of :meth:`to_dict`)."""
        try:
            scaling = {
                k: FeatureScaling.from_dict(v, feature=k) for k, v in data["scaling"].items()
            }
            behavior = LinearMap.from_coefficients(
                data["behavior"]["features"],
                data["behavior"]["coefficients"],
                BEHAVIOR_KEYS,
                where="behavior",
            )
            attention = LinearMap.from_coefficients(
                data["attention"]["features"],
                data["attention"]["coefficients"],
                ATTENTION_KEYS,
                where="attention",
            )
            s_tdbm = LinearMap.from_coefficients(
                data["s_tdbm"]["features"],
                {"s_tdbm": data["s_tdbm"]["coefficients"]},
                ("s_tdbm",),
                where="s_tdbm",
            )
            pca = data.get("pca") or {}
        except KeyError as exc:
            raise MappingError(f"fit payload lacks field {exc.args[0]!r}") from None
        except TypeError as exc:
            raise MappingError(f"fit payload is malformed: {exc}") from None
        evr = pca.get("explained_variance_ratio")
        boot = data.get("bootstrap")
        params = data.get("params")
        clip = data.get("scaled_clip")
        if clip is not None and (isinstance(clip, str) or len(clip) != 2):
            raise MappingError(f"scaled_clip must be [low, high] or null; got {clip!r}")
        return cls(
            model=str(data.get("model", "fit")),
            feature_set=data.get("feature_set", DEFAULT_FEATURE_SET),
            scaling=scaling,
            behavior=behavior,
            attention=attention,
            s_tdbm=s_tdbm,
            explained_variance_ratio=None if evr is None else _arr(evr),
            pc1_loadings=pca.get("pc1_loadings"),
            pca_mean=None if pca.get("mean") is None else _arr(pca["mean"]),
            pca_components=None
            if pca.get("components") is None
            else np.array([_arr(row) for row in pca["components"]]),
            lasso_log10_alpha=data.get("lasso_log10_alpha"),
            loocv_mae=data.get("loocv_mae"),
            loco_mae=data.get("loco_mae"),
            bootstrap=None if boot is None else BootstrapSummary.from_dict(boot),
            reliability=data.get("reliability"),
            params=None if params is None else FitParams.from_dict(params, stored=True),
            scaled_clip=None if clip is None else (clip[0], clip[1]),
            rate_min_window_s=data.get("rate_min_window_s"),
            id=data.get("id"),
            created_at=data.get("created_at"),
            n_responses=data.get("n_responses"),
            n_participants=data.get("n_participants"),
            n_clips=data.get("n_clips"),
            response_id_min=data.get("response_id_min"),
            response_id_max=data.get("response_id_max"),
            figures=list(data.get("figures") or []),
            notes=dict(data.get("notes") or {}),
        )


def _floats(values: np.ndarray | Sequence[float]) -> list[float | None]:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(values, dtype=float)]


def _arr(values: Sequence[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def _list_or_none(values: tuple[str, ...] | None) -> list[str] | None:
    return None if values is None else list(values)
