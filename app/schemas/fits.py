"""The body of ``POST /api/v1/fits`` (DESIGN §10): which features, method and bootstrap a refit
uses. Unknown keys and non-finite numbers are refused (a 422 naming the field);
:meth:`FitRequest.params` turns the body into :class:`analysis.mapping.FitParams`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from analysis.mapping import FitParams
from analysis.mapping.record import PAPER_ATTENTION_FEATURES, PAPER_BEHAVIOR_FEATURES

__all__ = ["FitRequest"]


class FitRequest(BaseModel):
    """Optional body of ``POST /fits``; every field may be left out."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    feature_set: Literal["paper", "extended"] = Field(
        "paper",
        description="Named feature set: the paper's ten, or the ten plus the extended "
        "features (docs/trajectory_core.md). Lasso values are reported for every feature of "
        "the set; the maps use the given lists, the paper's lists, or threshold selection.",
    )
    behavior_features: list[str] | None = Field(
        None,
        description="Features of the behaviour and S_TDBM maps; default the paper's "
        f"{list(PAPER_BEHAVIOR_FEATURES)}, or selection by behavior_threshold when given.",
    )
    attention_features: list[str] | None = Field(
        None,
        description=f"Features of the attention map; default {list(PAPER_ATTENTION_FEATURES)}.",
    )
    behavior_threshold: float | None = Field(
        None, description="Select behaviour features with log10 α >= this (Lasso, Fig. 4)."
    )
    attention_threshold: float | None = Field(None, description="Same for attention.")
    n_boot: int = Field(200, ge=0, le=5000, description="Bootstrap replicates (participants).")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="Seed of the bootstrap (≥ 0).")
    method: Literal["lasso_ols", "ridge", "elastic_net"] = Field(
        "lasso_ols",
        description="How the maps are fitted on their features: the paper's OLS, or ridge or "
        "elastic net with the penalty chosen by inner cross-validation over clips "
        "(docs/mapping.md, 'Methods'). Penalised fits carry no bootstrap.",
    )
    transforms: Literal["declared", "linear"] = Field(
        "declared",
        description="'declared': each feature's transform (inverse, log, linear) before the "
        "scaling, scaled values clipped, short-window count rates shrunk; 'linear': none of "
        "these (the scaling of fits made before transforms existed).",
    )

    def params(self) -> FitParams:
        def choose(given: list[str] | None, threshold: float | None, default: tuple[str, ...]):
            if given is not None:
                return tuple(given)
            return None if threshold is not None else default

        return FitParams(
            behavior_features=choose(
                self.behavior_features, self.behavior_threshold, PAPER_BEHAVIOR_FEATURES
            ),
            attention_features=choose(
                self.attention_features, self.attention_threshold, PAPER_ATTENTION_FEATURES
            ),
            behavior_threshold=self.behavior_threshold,
            attention_threshold=self.attention_threshold,
            n_boot=self.n_boot,
            seed=self.seed,
            feature_set=self.feature_set,
            method=self.method,
            transforms=self.transforms,
        )
