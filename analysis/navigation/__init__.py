"""TDBM-aware navigation (paper §V): AutonoVi-style candidates, collision elimination, the
AutonoVi and TDBM proximity costs, and a closed-loop comparison in SUMO (:mod:`.closed_loop`,
which needs the ``sim`` extra and is not imported here)."""

from analysis.errors import SceneError
from analysis.navigation.bicycle import BicycleParams, Rollout, rollout
from analysis.navigation.candidates import CandidateParams, Candidates, sample_candidates
from analysis.navigation.collision import CollisionParams
from analysis.navigation.costs import (
    CostWeights,
    ProximityParams,
    attention_weight,
    autonovi_proximity,
    risk_weight,
    tdbm_proximity,
)
from analysis.navigation.planner import (
    POLICIES,
    Ego,
    Evaluation,
    Neighbor,
    PlannerConfig,
    PlannerRoad,
    Scene,
    evaluate,
)
from analysis.navigation.safety import SafetyParams, observed_acceleration, rss_min_gap
from analysis.navigation.scores import (
    NeighborScores,
    ScoreError,
    scores_from_features,
    scores_from_histories,
)

__all__ = [
    "POLICIES",
    "BicycleParams",
    "CandidateParams",
    "Candidates",
    "CollisionParams",
    "CostWeights",
    "Ego",
    "Evaluation",
    "Neighbor",
    "NeighborScores",
    "PlannerConfig",
    "PlannerRoad",
    "ProximityParams",
    "Rollout",
    "SafetyParams",
    "Scene",
    "SceneError",
    "ScoreError",
    "attention_weight",
    "autonovi_proximity",
    "evaluate",
    "observed_acceleration",
    "risk_weight",
    "rollout",
    "rss_min_gap",
    "sample_candidates",
    "scores_from_features",
    "scores_from_histories",
    "tdbm_proximity",
]
