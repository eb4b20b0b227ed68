"""Every number of a closed-loop episode: the situations, the policies and their free weights,
the scene scripts and the metric thresholds (no magic numbers elsewhere in the package).

Policies (docs/navigation.md, "Closed loop"): all share the candidates, the base cost terms
(route, smoothness, lane change, speed) and the seeds; they differ only in the proximity term
and in the scores it sees.

=================  ==========================================================================
``base``           no proximity cost at all (``F = 0``): the speed reference of the tuning
``autonovi``       AutonoVi's ``F · exp(-d / λ)`` (Best et al. 2017; ``λ`` = 1 m is the
                   original form, the tuning may lengthen it)
``tdbm-blind``     the TDBM cost with NEUTRAL scores (S = 0, every attention 0) for every
                   neighbour: the cost's shape without identification
``tdbm-online``    the TDBM cost with each neighbour's scores computed online from its recent
                   history by the chosen model (the method)
``tdbm-oracle``    the TDBM cost with each neighbour scored by its SUMO driver type (the
                   model's median per type): an upper bound, not the method
=================  ==========================================================================
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from analysis.errors import InputError
from analysis.navigation.costs import CostWeights, ProximityParams
from analysis.navigation.planner import PlannerConfig
from analysis.navigation.safety import SafetyParams
from analysis.simulation.drivers import HIGH_RISK_TYPES

__all__ = [
    "HIGH_RISK_TYPES",
    "POLICIES",
    "SITUATIONS",
    "TUNED_POLICIES",
    "EpisodeConfig",
    "MetricParams",
    "PolicyWeights",
    "SceneParams",
    "planner_config",
]

#: Situations by key (docs/navigation.md describes how each is placed and scripted).
#: (a)-(e) only place drivers, whose type decides what they do (the primary test); the
#: ``-scripted`` ones command a car of an ordinary type every step (a transfer test: behaviours
#: no rated clip showed); ``stress`` attacks the safety layer.
SITUATIONS: dict[str, str] = {
    "a": "a lane switcher ahead in the ego's lane",
    "b": "a tailgater behind the ego in its lane",
    "c": "dense slow traffic in every lane, the ego's leader a brake checker",
    "d": "a cutter behind in the next lane, held up by a slow car ahead of it",
    "e": "free traffic of the study's mix and density, nothing placed",
    "a-scripted": "weaving/aggressive car scripted to switch lanes across the ego's lane ahead",
    "b-scripted": "aggressive car scripted to tailgate the ego",
    "c-scripted": "dense slow traffic, the ego's leader scripted to surge and brake hard",
    "d-scripted": "aggressive car scripted to cut in ahead of the ego and brake",
    "stress": "attacks on the safety layer: a leader braking to a stop at b_max, a cut-in at "
    "SUMO's smallest gap, a cut-out revealing a stopped car (one per seed, seed mod 3)",
}

#: Closed-loop policies that can be requested (``base`` is internal: the tuning's reference).
POLICIES: tuple[str, ...] = ("autonovi", "tdbm-blind", "tdbm-online", "tdbm-oracle")
ALL_POLICIES: tuple[str, ...] = ("base", *POLICIES)

#: Policies whose weights the tuning chooses, each on its own grid search (the oracle included:
#: an upper bound tuned with another policy's weights would understate it).
TUNED_POLICIES: tuple[str, ...] = ("autonovi", "tdbm-blind", "tdbm-online", "tdbm-oracle")


@dataclass(frozen=True)
class PolicyWeights:
    """The free weights of the proximity costs (the tuning's search space).

    Attributes
    ----------
    f_vehicle : float
        AutonoVi's ``F`` [1/s].
    autonovi_scale_m : float
        AutonoVi's distance scale ``λ`` [m] in ``F exp(-d/λ)``.
    proximity : float
        TDBM weight ``w`` [1/s] multiplying ``∫ Σ c(n) dt``.
    d_t : float
        TDBM near threshold [m]; ``d_t2 = d_t + d_t2_extra_m`` keeps the far ramp's length.
    d_t2_extra_m : float
        [m].
    """

    f_vehicle: float = CostWeights().f_vehicle
    autonovi_scale_m: float = ProximityParams().autonovi_scale
    proximity: float = CostWeights().proximity
    d_t: float = ProximityParams().d_t
    d_t2_extra_m: float = ProximityParams().d_t2 - ProximityParams().d_t


@dataclass(frozen=True)
class SceneParams:
    """Placement and scripts of the situations (see docs/navigation.md).

    Distances [m], speeds [m/s], times [s], decelerations [m/s²].
    """

    #: the road is cleared this far behind / ahead of the ego's insertion point
    clear_behind_m: float = 100.0
    clear_ahead_m: float = 80.0
    #: SUMO inserts a vehicle only where it is safe: wait this many steps at most
    insert_wait_steps: int = 20
    #: the ego is inserted this far behind the scene, then moved to its place
    ego_insert_back_m: float = 40.0
    ego_start_speed: float = 27.0
    # (a) the lane switcher: starts ahead in the ego's lane, moves between the ego's lane and
    # one neighbouring lane (drawn per seed) every switch period, at a capped speed, into the
    # lane of an ego approaching within the cut range behind it
    a_gap_m: tuple[float, float] = (15.0, 25.0)
    a_speed_factor: float = 0.85
    a_switch_period_s: tuple[float, float] = (3.0, 5.0)
    a_first_switch_s: tuple[float, float] = (1.0, 3.0)
    a_weaving_share: float = 0.5
    a_cut_range_m: float = 30.0
    # (b) the tailgater: Krauss headway and standstill gap of a real tailgater, no lane changes
    b_gap_m: tuple[float, float] = (8.0, 12.0)
    b_tau_s: float = 0.25
    b_min_gap_m: float = 0.5
    b_insert_back_m: float = 15.0
    # (c) a slow car in every lane; the one in the ego's lane is risky, alternates between
    # surging and braking hard, and follows the ego into another lane as its leader
    c_slow_speed: float = 15.0
    c_ahead_m: tuple[float, float] = (30.0, 45.0)
    c_ego_gap_m: tuple[float, float] = (45.0, 60.0)
    c_surge_speed: float = 19.0
    c_surge_s: tuple[float, float] = (2.5, 4.0)
    c_brake_speed: float = 4.0
    c_brake_s: tuple[float, float] = (1.0, 2.0)
    c_brake_decel: float = 6.0
    c_weaving_share: float = 0.5
    # (d) the cut-in: an aggressive car in a neighbouring lane behind the ego, held at the
    # ego's speed during the pre-roll, then released faster; it keeps to a lane next to the
    # ego's while it passes, and once its rear is the cut gap ahead of the ego's front it
    # changes into the ego's lane and brakes for a moment
    d_behind_m: tuple[float, float] = (10.0, 20.0)
    d_speed_gain: float = 5.0
    d_cut_gap_m: tuple[float, float] = (3.0, 8.0)
    d_brake_speed_drop: float = 5.0
    d_brake_s: float = 2.0
    #: its lateral speed [m/s] and the time it takes to cross into the ego's lane [s]
    d_max_speed_lat: float = 2.0
    d_cross_s: float = 2.5
    # stress (one attack per seed, seed mod 3: brake, cut-in, cut-out). brake: a leader ahead
    # in the ego's lane at a legal headway (the ego starts 30-40 m behind it, ≥ 1.4 s at its
    # speed) brakes to a standstill at b_max 2-6 s into the controlled time. cut-in: the cut-in
    # of (d) with the gap SUMO's minGap of the cutting car (the least its lane changing keeps).
    # cut-out: a stopped car is put 60-80 m ahead of the ego's leader when the planner takes
    # over; the leader drives on blind to it and leaves the lane 1.5 s before reaching it.
    s_lead_speed: float = 22.0
    s_lead_ahead_m: float = 25.0
    s_gap_m: tuple[float, float] = (30.0, 40.0)
    s_brake_after_s: tuple[float, float] = (2.0, 6.0)
    s_b_max: float = SafetyParams().b_max
    s_stop_ahead_m: tuple[float, float] = (60.0, 80.0)
    s_cut_out_headway_s: float = 1.5
    s_cut_out_speed_lat: float = 3.0
    # placement-only situations (their drivers' types do the rest): (c) puts this many slow
    # cars in every lane, this far apart, and caps the brake checker at this speed, above the
    # slow cars', so its surges reach the gap ahead; (d) puts a slower car this far ahead of
    # the ego in the cutter's lane, which the cutter (capped this much over the desired speed)
    # reaches about when it has passed the ego, so it wants the ego's lane just ahead of it;
    # (e) drives the study's mix at its density for its own controlled time, clearing only
    # this much around the ego's insertion point
    c_cars_per_lane: int = 3
    c_spacing_m: tuple[float, float] = (25.0, 35.0)
    c_checker_speed: float = 18.0
    d_blocker_ahead_m: tuple[float, float] = (60.0, 80.0)
    d_blocker_speed_factor: float = 0.8
    d_cutter_speed_gain: float = 3.0
    e_demand_vphpl: float = 1000.0
    e_duration_s: float = 100.0
    e_clear_m: float = 30.0
    #: a scripted lane change ends once the car's centre is this close to the lane's [m]
    settled_m: float = 0.3
    #: SUMO laneChangeMode of scripted cars: no own lane changes; TraCI requests avoid
    #: immediate collisions (bits 8-9 = 1)
    scripted_lc_mode: int = 256


@dataclass(frozen=True)
class MetricParams:
    """Thresholds of the metrics (docs/navigation.md, "Metrics")."""

    #: TET / TIT thresholds T* [s] (Minderhoud & Bovy 2001 use 1.5-3 s)
    ttc_thresholds_s: tuple[float, ...] = (1.5, 3.0)
    #: exposure: a high-risk driver at TTC below this [s] ...
    exposure_ttc_s: float = 3.0
    #: ... or following / leading the ego at a time headway below this [s]
    exposure_headway_s: float = 1.0
    #: time-headway threshold of the headway shares [s]
    headway_s: float = 1.0
    #: "time within d_t" of high-risk drivers uses this fixed d_t [m], whatever the tuning
    d_t: float = ProximityParams().d_t
    lateral_scale: float = ProximityParams().lateral_scale
    #: a reported minimum TTC is capped here [s] (= never closing within this time)
    ttc_cap_s: float = 10.0
    #: TTC histogram bin edges [s] (seconds per bin, the last bin open-ended)
    ttc_bins_s: tuple[float, ...] = (0.0, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0)
    #: nuPlan devkit's comfort bounds (ego_is_comfortable; motional/nuplan-devkit,
    #: nuplan/planning/script/config/common/simulation_metric/low_level/*.yaml)
    max_lon_accel: float = 2.40
    min_lon_accel: float = -4.05
    max_abs_lat_accel: float = 4.89
    max_abs_yaw_rate: float = 0.95
    max_abs_yaw_accel: float = 1.93
    max_abs_lon_jerk: float = 4.13
    max_abs_mag_jerk: float = 8.37
    #: nuPlan's derivative filter (Savitzky-Golay, state_extractors.approximate_derivatives)
    savgol_window: int = 5
    savgol_order: int = 2


@dataclass(frozen=True)
class EpisodeConfig:
    """One closed-loop episode = one situation × one policy × one seed.

    Attributes
    ----------
    situation : {"a", "b", "c", "d", "stress"}
    policy : {"base", "autonovi", "tdbm-blind", "tdbm-online", "tdbm-oracle"}
    seed : int
        Every random draw of the episode comes from it (SUMO's seed, the scene's draws).
    weights : PolicyWeights
        The proximity weights (tuned values are loaded by :mod:`.tuning`).
    duration_s : float
        Controlled time after the pre-roll [s].
    warmup_s : float
        Ambient traffic before the scene is placed [s].
    preroll_s : float
        After placing the scene SUMO drives the ego for this long [s], so every neighbour has
        a history to be scored from and the situation has formed.
    lanes, demand_vphpl, road_length_m
        The freeway (3 lanes × 3.7 m of :mod:`analysis.simulation`), ambient demand
        [veh/h/lane], section length [m].
    ego_x_m, ego_lane
        Where the scene is placed [m] and the ego's lane (1 = leftmost).
    max_speed_factor : float
        The ego's speed cap as a multiple of the speed limit (AutonoVi's traffic rules).
    sensing_range_m, max_neighbors
        Vehicles within ±range along the road are neighbours, the nearest ``max_neighbors``.
    horizon_s : float
        Planning horizon [s].
    score_window_s, score_every_s, min_history_s : float
        Online scoring: window, period and the least history scored [s].
    tail_s : float
        SUMO runs this long after the controlled time (nothing is measured there) [s].
    record : bool
        Keep per-step frames (for the rendered clip).
    identify : bool
        Measure identification: every ``identify_every_s`` seconds of control, score every
        sensed vehicle from its last ``h`` seconds for each ``h`` of
        :data:`analysis.navigation.identification.HISTORY_S` (rows of
        :attr:`EpisodeResult.identification`). It does not change the driving.
    """

    situation: str
    policy: str
    seed: int
    weights: PolicyWeights = field(default_factory=PolicyWeights)
    duration_s: float = 25.0
    warmup_s: float = 30.0
    preroll_s: float = 8.0
    lanes: int = 3
    demand_vphpl: float = 800.0
    road_length_m: float = 2500.0
    ego_x_m: float = 300.0
    ego_lane: int = 2
    max_speed_factor: float = 1.05
    sensing_range_m: float = 120.0
    max_neighbors: int = 30
    horizon_s: float = 3.0
    score_window_s: float = 15.0
    score_every_s: float = 1.0
    min_history_s: float = 2.0
    tail_s: float = 1.0
    scene: SceneParams = field(default_factory=SceneParams)
    metrics: MetricParams = field(default_factory=MetricParams)
    record: bool = False
    identify: bool = False
    identify_every_s: float = 5.0

    def __post_init__(self) -> None:
        if self.situation not in SITUATIONS:
            raise InputError(
                f"situation must be one of {sorted(SITUATIONS)}; got {self.situation!r}"
            )
        if self.policy not in ALL_POLICIES:
            raise InputError(f"policy must be one of {ALL_POLICIES}; got {self.policy!r}")
        if not 1 <= self.ego_lane <= self.lanes:
            raise InputError(f"ego_lane must be in 1..{self.lanes}; got {self.ego_lane}")
        for name in ("duration_s", "warmup_s", "preroll_s", "score_every_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0; got {getattr(self, name)}")

    @property
    def controlled_s(self) -> float:
        """Controlled time [s]: ``duration_s``, or for free traffic (e) its own, long enough
        to drive a few kilometres."""
        return self.scene.e_duration_s if self.situation == "e" else self.duration_s

    @property
    def scores(self) -> str:
        """Where the TDBM cost's scores come from: none, neutral, online or by-type."""
        return {
            "base": "none",
            "autonovi": "none",
            "tdbm-blind": "neutral",
            "tdbm-online": "online",
            "tdbm-oracle": "by-type",
        }[self.policy]

    @property
    def cost(self) -> str:
        """The planner's proximity cost (``analysis.navigation.planner.POLICIES``)."""
        return "tdbm" if self.policy.startswith("tdbm") else "autonovi"

    def key(self) -> str:
        """A short digest of everything but the seed, situation, policy and what only records
        (``record``, ``identify``): rows of a results file are reused only for the same
        settings."""
        d = asdict(self)
        for k in ("situation", "policy", "seed", "record", "identify", "identify_every_s"):
            d.pop(k)
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]

    def row(self) -> dict[str, Any]:
        """The config's columns in ``episodes.csv``."""
        w = self.weights
        return {
            "situation": self.situation,
            "policy": self.policy,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "f_vehicle": w.f_vehicle,
            "autonovi_scale_m": w.autonovi_scale_m,
            "proximity": w.proximity,
            "d_t": w.d_t,
            "config_key": self.key(),
        }


def planner_config(cfg: EpisodeConfig, base: PlannerConfig | None = None) -> PlannerConfig:
    """The planner settings of the episode's policy (its weights on top of ``base``)."""
    base = base if base is not None else PlannerConfig()
    w = cfg.weights
    f = 0.0 if cfg.policy == "base" else w.f_vehicle
    weights = replace(base.weights, f_vehicle=f, proximity=w.proximity)
    prox = replace(
        base.proximity,
        d_t=w.d_t,
        d_t2=w.d_t + w.d_t2_extra_m,
        autonovi_scale=w.autonovi_scale_m,
    )
    return replace(base, weights=weights, proximity=prox)
