"""Closed-loop experiment: AutonoVi's and TDBM's proximity costs driving an ego in SUMO
(paper §V, DESIGN §7; docs/navigation.md, "Closed loop").

==============  ==============================================================================
module          job
==============  ==============================================================================
``config``      :class:`EpisodeConfig` (every number), situations, policies, weights
``scene``       placement of each situation and the risky cars' scripts
``control``     the control step: read SUMO, score the neighbours, plan, move the ego
``metrics``     pure metric functions (TTC, TET, TIT, DRAC, exposure, comfort) + accumulator
``episode``     :func:`run_episode`: one episode through ``simulation.run.run_scenario``
``runner``      many episodes across processes, resumable ``episodes.csv``
``stats``       bootstrap summaries over seeds and paired differences
``tuning``      the grid search of each policy's free weights on training seeds
``report``      the Markdown tables
==============  ==============================================================================

``libsumo`` is imported only when an episode runs (the ``sim`` extra).
"""

from analysis.navigation.closed_loop.config import (
    HIGH_RISK_TYPES,
    POLICIES,
    SITUATIONS,
    TUNED_POLICIES,
    EpisodeConfig,
    MetricParams,
    PolicyWeights,
    SceneParams,
    planner_config,
)
from analysis.navigation.closed_loop.control import (
    NEUTRAL,
    Frame,
    online_scores,
    type_scores,
)
from analysis.navigation.closed_loop.episode import EpisodeResult, run_episode

__all__ = [
    "HIGH_RISK_TYPES",
    "NEUTRAL",
    "POLICIES",
    "SITUATIONS",
    "TUNED_POLICIES",
    "EpisodeConfig",
    "EpisodeResult",
    "Frame",
    "MetricParams",
    "PolicyWeights",
    "SceneParams",
    "online_scores",
    "planner_config",
    "run_episode",
    "type_scores",
]
