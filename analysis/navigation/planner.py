"""Evaluate a traffic scene: neighbours' scores, every candidate's cost terms, best per policy.

This is the library behind ``POST /api/v1/planner/evaluate`` (DESIGN §10) and the closed loop.
Positions are vehicle *centres* in the road frame (``x`` along travel, ``y`` from the left edge,
[m]); lanes are numbered 1 = leftmost.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from analysis.errors import SceneError
from analysis.navigation.bicycle import BicycleParams
from analysis.navigation.candidates import (
    CandidateParams,
    Candidates,
    candidates_from_controls,
    sample_candidates,
)
from analysis.navigation.collision import (
    CollisionParams,
    Predicted,
    first_collision,
    predict_constant_acceleration,
)
from analysis.navigation.costs import (
    CostWeights,
    ProximityParams,
    attention_weight,
    proximity_integrals,
    risk_weight,
    smoothness_route_speed,
)
from analysis.navigation.safety import (
    SafetyDecision,
    SafetyParams,
    assess,
    choose,
    impact_speed,
)
from analysis.navigation.scores import NeighborScores
from analysis.road import DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH, Road

__all__ = [
    "POLICIES",
    "Ego",
    "Evaluation",
    "Neighbor",
    "PlannerConfig",
    "PlannerRoad",
    "Scene",
    "evaluate",
]

#: The two proximity costs a scene can be evaluated with.
POLICIES: tuple[str, ...] = ("tdbm", "autonovi")

#: Max elements of one candidates × neighbours × steps block: bounds memory (~8 MB per array)
#: for the largest allowed scenes while keeping blocks large enough for numpy to be efficient.
_BLOCK = 1_000_000


@dataclass(frozen=True)
class PlannerRoad(Road):
    """The :class:`analysis.road.Road` a scene is planned on, with what the route adds.

    Attributes
    ----------
    lanes, lane_width
        As :class:`analysis.road.Road` (1 = leftmost; [m]).
    speed_limit : float or None
        [m/s]; the desired speed when the ego gives none.
    route_lane : int or None
        Lane the route wants the ego in (AutonoVi's route deviation); None = any lane.
    """

    speed_limit: float | None = None
    route_lane: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.route_lane is not None and not 1 <= self.route_lane <= self.lanes:
            raise SceneError(f"`route_lane` must be in 1..{self.lanes}; got {self.route_lane}")


@dataclass(frozen=True)
class Ego:
    """The planning vehicle. ``x, y`` [m] centre, ``speed`` [m/s], ``heading`` [rad],
    ``accel`` [m/s²] and ``steer`` [rad] now, ``desired_speed`` [m/s] (None: the road's speed
    limit, else the current speed), ``length``/``width`` [m], ``lane`` (None: from ``y``)."""

    x: float
    y: float
    speed: float
    heading: float = 0.0
    lane: int | None = None
    accel: float = 0.0
    steer: float = 0.0
    desired_speed: float | None = None
    length: float = DEFAULT_VEHICLE_LENGTH
    width: float = DEFAULT_VEHICLE_WIDTH


@dataclass(frozen=True)
class Neighbor:
    """Another vehicle, predicted at its constant observed acceleration ``accel`` [m/s²] (0:
    constant velocity) down to a stop. Units as :class:`Ego`; ``scores`` are needed for the
    TDBM cost."""

    id: str
    x: float
    y: float
    speed: float
    heading: float = 0.0
    lane: int | None = None
    length: float = DEFAULT_VEHICLE_LENGTH
    width: float = DEFAULT_VEHICLE_WIDTH
    scores: NeighborScores | None = None
    accel: float = 0.0


@dataclass(frozen=True)
class Scene:
    """One planning instant."""

    road: PlannerRoad
    ego: Ego
    neighbors: Sequence[Neighbor] = ()
    horizon_s: float = 3.0
    dt: float = 0.1


@dataclass(frozen=True)
class PlannerConfig:
    """Every tunable of the planner, documented in the dataclasses it groups."""

    weights: CostWeights = field(default_factory=CostWeights)
    proximity: ProximityParams = field(default_factory=ProximityParams)
    candidates: CandidateParams = field(default_factory=CandidateParams)
    collision: CollisionParams = field(default_factory=CollisionParams)
    bicycle: BicycleParams = field(default_factory=BicycleParams)
    safety: SafetyParams = field(default_factory=SafetyParams)


@dataclass(frozen=True)
class Evaluation:
    """Result of :func:`evaluate`.

    Attributes
    ----------
    neighbor_ids : list of str
    s_tdbm : ndarray of shape (N,)
        NaN where a neighbour has no scores (AutonoVi-only evaluation).
    attention : ndarray of shape (N, 4)
        Raw attentions (``following, preceding, adjacent, far``), NaN without scores.
    risk : ndarray of shape (N,)
        Risk weight ρ of fix (2).
    candidates : Candidates
    collision_step : ndarray of int, shape (K,)
        First colliding step, -1 if none.
    collision_free : ndarray of bool, shape (K,)
        Feasible and collision-free.
    terms : dict of str to ndarray of shape (K,)
        ``route``, ``smoothness``, ``lane_change``, ``speed`` and ``proximity_<policy>``.
    total : dict of str to ndarray of shape (K,)
        Total cost per policy.
    best : dict of str to int
        Index of the chosen candidate per policy (after the safety layer).
    rss_admissible : ndarray of bool, shape (K,)
        Candidates that keep the RSS rules over the horizon (:mod:`.safety`).
    safety : dict of str to SafetyDecision
        Per policy: the cost's own choice, whether the safety layer overrode it and why.
    rss_violated : list of str
        Neighbours in the ego's path ahead closer than the RSS distance now.
    """

    neighbor_ids: list[str]
    s_tdbm: np.ndarray
    attention: np.ndarray
    risk: np.ndarray
    candidates: Candidates
    collision_step: np.ndarray
    collision_free: np.ndarray
    terms: dict[str, np.ndarray]
    total: dict[str, np.ndarray]
    best: dict[str, int]
    rss_admissible: np.ndarray
    safety: dict[str, SafetyDecision]
    rss_violated: list[str]

    @property
    def emergency(self) -> bool:
        """The RSS distance is violated now, or no candidate is safe."""
        return any(d.emergency for d in self.safety.values())

    def best_id(self, policy: str) -> str:
        return self.candidates.ids[self.best[policy]]


def _keep_target(
    road: PlannerRoad,
    lane: int,
    ego: Ego,
    nbrs: Sequence[Neighbor],
    p: SafetyParams,
    horizon_s: float,
) -> float:
    """Where keeping the lane goes [m]: the lane centre, moved aside (within the lane) to
    leave the lateral margin (plus 0.1 m) to a car of a neighbouring lane that reaches into
    the lane and is alongside now or will be within the horizon (re-centring would steer the
    ego into its side)."""
    centre = float(road.lane_centre(lane))
    half = 0.5 * road.lane_width
    left = centre - half + 0.5 * ego.width
    right = centre + half - 0.5 * ego.width
    for b in nbrs:  # ≤ 200 records, a comparison each
        dx = b.x - ego.x
        closing = max(0.0, (ego.speed - b.speed) * np.sign(dx)) * horizon_s
        apart = abs(dx) - 0.5 * (ego.length + b.length)
        off = abs(b.y - centre)  # its centre in the next lane, its body reaching into ours
        if apart >= p.alongside_margin + closing or not half <= off < road.lane_width:
            continue
        clear = 0.5 * (ego.width + b.width) + p.lateral_margin + 0.1
        if b.y < ego.y:
            left = max(left, b.y + clear)
        else:
            right = min(right, b.y - clear)
    if left > right:  # no room for both margins: halfway between the two
        return 0.5 * (left + right)
    return float(np.clip(centre, left, right))


def evaluate(
    scene: Scene,
    *,
    policies: Sequence[str] = POLICIES,
    config: PlannerConfig = PlannerConfig(),
    controls: tuple[list[str], np.ndarray, np.ndarray] | None = None,
) -> Evaluation:
    """Cost every candidate of ``scene`` under the requested policies.

    Parameters
    ----------
    scene : Scene
    policies : sequence of {"tdbm", "autonovi"}
        Proximity costs to evaluate; "tdbm" needs every neighbour's ``scores``.
    config : PlannerConfig
    controls : (ids, steer (K, T), accel (K, T)) or None
        Client-given candidates as controls [rad], [m/s²]; None samples the default set.

    Returns
    -------
    Evaluation

    Raises
    ------
    SceneError
        Unknown policy, or "tdbm" requested with a neighbour lacking scores.
    """
    unknown = [p for p in policies if p not in POLICIES]
    if unknown or not policies:
        raise SceneError(f"policies must be a non-empty subset of {POLICIES}; got {list(policies)}")
    road, ego = scene.road, scene.ego
    lane = ego.lane if ego.lane is not None else int(road.lane_of(ego.y))
    cands = _candidates(scene, lane, config, controls)
    nbrs = list(scene.neighbors)
    pred = _predict(nbrs, n_steps=cands.states.steer.shape[1], dt=scene.dt)
    s_tdbm, attention = _scores(nbrs)
    risk = risk_weight(s_tdbm, config.proximity.risk_scale)
    place_w, far_w = _tdbm_weights(nbrs, s_tdbm, attention, risk, policies, config.proximity)
    f_vehicle = config.weights.f_vehicle if "autonovi" in policies else None
    collision_step, prox_tdbm, prox_auto = _collisions_and_proximity(
        scene, cands, pred, place_w, far_w, f_vehicle, config
    )
    prox_tdbm *= config.weights.proximity
    terms = _base_terms(scene, cands, lane, config)
    ok = cands.feasible & (collision_step < 0)
    # the safety layer (one for the endpoint and the closed loop): RSS rules, then the cost's
    # choice among the safe candidates, or the harm-limiting fallback
    state = assess(cands, ego.length, ego.width, pred, config.safety, road.lane_width)
    needs_impact = not (ok & state.admissible).any()
    impact = (
        impact_speed(cands, ego.length, ego.width, pred, state.followers) if needs_impact else None
    )
    base = terms["route"] + terms["smoothness"] + terms["lane_change"] + terms["speed"]
    total: dict[str, np.ndarray] = {}
    best: dict[str, int] = {}
    safety: dict[str, SafetyDecision] = {}
    for p in POLICIES:
        if p not in policies:
            continue
        terms[f"proximity_{p}"] = prox_tdbm if p == "tdbm" else prox_auto
        total[p] = base + terms[f"proximity_{p}"]
        safety[p] = choose(total[p], cands, ok, state, impact, config.safety)
        best[p] = safety[p].chosen
    return Evaluation(
        neighbor_ids=[b.id for b in nbrs],
        s_tdbm=s_tdbm,
        attention=attention,
        risk=risk,
        candidates=cands,
        collision_step=collision_step,
        collision_free=ok,
        terms=terms,
        total=total,
        best=best,
        rss_admissible=state.admissible,
        safety=safety,
        rss_violated=[b.id for b, v in zip(nbrs, state.violated_now, strict=True) if v],
    )


def _candidates(
    scene: Scene,
    lane: int,
    config: PlannerConfig,
    controls: tuple[list[str], np.ndarray, np.ndarray] | None,
) -> Candidates:
    """The default candidate set of the scene, or the client's controls rolled out."""
    road, ego, dt = scene.road, scene.ego, scene.dt
    if controls is None:
        return sample_candidates(
            x=ego.x,
            y=ego.y,
            heading=ego.heading,
            speed=ego.speed,
            lane=lane,
            road=road,
            horizon_s=scene.horizon_s,
            dt=dt,
            ego_width=ego.width,
            params=config.candidates,
            bicycle=config.bicycle,
            keep_y=_keep_target(road, lane, ego, scene.neighbors, config.safety, scene.horizon_s),
        )
    ids, steer, accel = controls
    return candidates_from_controls(
        ids,
        steer,
        accel,
        x=ego.x,
        y=ego.y,
        heading=ego.heading,
        speed=ego.speed,
        lane=lane,
        road=road,
        dt=dt,
        ego_width=ego.width,
        bicycle=config.bicycle,
    )


def _predict(nbrs: Sequence[Neighbor], *, n_steps: int, dt: float) -> Predicted:
    """Every neighbour at its constant acceleration over the candidates' steps."""

    def field_of(name: str) -> np.ndarray:
        return np.array([getattr(b, name) for b in nbrs], dtype=np.float64)

    return predict_constant_acceleration(
        *(field_of(f) for f in ("x", "y", "speed", "heading", "accel", "length", "width")),
        n_steps=n_steps,
        dt=dt,
    )


def _scores(nbrs: Sequence[Neighbor]) -> tuple[np.ndarray, np.ndarray]:
    """``S_TDBM`` (N,) and the raw attentions (N, 4) of the neighbours, NaN without scores."""
    n = len(nbrs)
    s_tdbm = np.full(n, np.nan)
    attention = np.full((n, 4), np.nan)
    for i, b in enumerate(nbrs):  # N ≤ 200 small records: copying fields, not maths
        if b.scores is not None:
            s_tdbm[i] = b.scores.s_tdbm
            attention[i] = b.scores.attention
    return s_tdbm, attention


def _tdbm_weights(
    nbrs: Sequence[Neighbor],
    s_tdbm: np.ndarray,
    attention: np.ndarray,
    risk: np.ndarray,
    policies: Sequence[str],
    prox: ProximityParams,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The TDBM cost's place (N, 3) and far (N,) weights; None when it is not evaluated.

    Raises
    ------
    SceneError
        When a neighbour has no scores.
    """
    if "tdbm" not in policies or not nbrs:
        return None, None
    missing = [b.id for b in nbrs if b.scores is None]
    if missing:
        raise SceneError(f"the TDBM cost needs scores for every neighbour; none for {missing}")
    if prox.paper_literal:
        return s_tdbm[:, None] * attention[:, :3], s_tdbm * attention[:, 3]
    aw = attention_weight(attention)
    return risk[:, None] * aw[:, :3], risk * aw[:, 3]


def _collisions_and_proximity(
    scene: Scene,
    cands: Candidates,
    pred: Predicted,
    place_w: np.ndarray | None,
    far_w: np.ndarray | None,
    f_vehicle: float | None,
    config: PlannerConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per candidate: its first colliding step (-1: none) and the unweighted TDBM and the
    AutonoVi proximity integrals (zeros for a cost not evaluated), in blocks of candidates."""
    st, ego, dt = cands.states, scene.ego, scene.dt
    k, n_steps = st.steer.shape
    n = len(scene.neighbors)
    # Cost the steps 1..T: the state at t = 0 is the same for every candidate.
    ex, ey = st.x[:, 1:], st.y[:, 1:]
    prox_tdbm = np.zeros(k)
    prox_auto = np.zeros(k)
    collision_step = np.full(k, -1, dtype=np.int64)
    block = max(1, _BLOCK // max(1, n * n_steps))
    for lo in range(0, k, block):  # blocks bound memory for the largest scenes (see _BLOCK)
        sl = slice(lo, lo + block)
        collision_step[sl] = first_collision(
            st.x[sl],
            st.y[sl],
            st.psi[sl],
            ego.length,
            ego.width,
            pred,
            params=config.collision,
            ev=st.v[sl],
            dt=dt,
        )
        if not n:
            continue
        t_cost, a_cost = proximity_integrals(
            ex[sl],
            ey[sl],
            pred.x[:, 1:],
            pred.y[:, 1:],
            place_w,
            far_w,
            dt=dt,
            road=scene.road,
            params=config.proximity,
            f_vehicle=f_vehicle,
        )
        if t_cost is not None:
            prox_tdbm[sl] = t_cost
        if a_cost is not None:
            prox_auto[sl] = a_cost
    return collision_step, prox_tdbm, prox_auto


def _base_terms(
    scene: Scene, cands: Candidates, lane: int, config: PlannerConfig
) -> dict[str, np.ndarray]:
    """The terms every policy shares: ``route``, ``smoothness``, ``lane_change``, ``speed``."""
    road, ego, st = scene.road, scene.ego, cands.states
    if road.route_lane is not None:
        y_ref = np.full(len(cands), float(road.lane_centre(road.route_lane)))
    else:
        y_ref = road.lane_centre(cands.end_lane)
    v_des = ego.desired_speed
    if v_des is None:
        v_des = road.speed_limit if road.speed_limit is not None else ego.speed
    route, smooth, speed = smoothness_route_speed(
        st.y[:, 1:],
        st.v[:, 1:],
        st.steer,
        st.accel,
        y_ref=y_ref,
        v_desired=float(v_des),
        steer0=ego.steer,
        accel0=ego.accel,
        dt=scene.dt,
        weights=config.weights,
    )
    lane_change = config.weights.lane_change * np.abs(cands.end_lane - lane).astype(np.float64)
    return {"route": route, "smoothness": smooth, "lane_change": lane_change, "speed": speed}
