"""The control step: read the scene from SUMO, score the neighbours, plan, move the ego.

Every step (0.1 s) the planner reads every vehicle within the sensing range through the
simulation's subscriptions, converted to the road frame by
:func:`analysis.sumo_geometry.sumo_to_road`, predicts them at the acceleration observed
over their last 0.5 s (:func:`analysis.navigation.safety.observed_acceleration`, the
endpoint's rule for histories),
evaluates the candidates with the episode's policy and moves the ego to the best candidate's
next state (:func:`analysis.sumo_geometry.road_to_sumo`, ``vehicle.moveToXY`` with
``keepRoute=2``, and ``setSpeed``). SUMO's own safety checks and lane changing are off for the
ego (``speedMode 0``, ``laneChangeMode 0``), so only the planner keeps it safe.

Scores by policy: ``tdbm-blind`` gives every neighbour :data:`NEUTRAL`; ``tdbm-online`` scores
every sensed vehicle every ``score_every_s`` from its last ``score_window_s`` seconds through
:func:`online_scores` (= :func:`analysis.navigation.scores.scores_from_histories`, the
endpoint's path), neutral until it has ``min_history_s`` of history; ``tdbm-oracle`` gives each
vehicle its SUMO type's median model scores (:func:`type_scores`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from analysis.navigation.closed_loop.config import HIGH_RISK_TYPES, EpisodeConfig
from analysis.navigation.closed_loop.metrics import (
    MetricsAccumulator,
    contact_at_fault,
    rectangles_overlap,
    step_conflicts,
)
from analysis.navigation.costs import attention_weight, risk_weight
from analysis.navigation.planner import (
    Ego,
    Evaluation,
    Neighbor,
    PlannerConfig,
    PlannerRoad,
    Scene,
    evaluate,
)
from analysis.navigation.safety import observed_acceleration
from analysis.navigation.scores import NeighborScores, ScoreError, scores_from_histories
from analysis.road import centre_to_front, front_to_centre
from analysis.sumo_geometry import SumoRoad, road_to_sumo, sumo_to_road

if TYPE_CHECKING:
    from analysis.mapping import Fit
    from analysis.navigation.bicycle import Rollout

__all__ = ["NEUTRAL", "Controller", "Frame", "Observation", "online_scores", "type_scores"]

NEUTRAL = NeighborScores(s_tdbm=0.0, attention=(0.0, 0.0, 0.0, 0.0), source="neutral")

_TYPE_SCORES: dict[int, dict[str, NeighborScores]] = {}


def online_scores(
    fit: Fit,
    hist: Mapping[str, Sequence[tuple[float, float, float, float]]],
    sizes: Mapping[str, tuple[float, float]],
    scored: Sequence[str],
    *,
    lane_width: float,
    lanes: int,
    window_s: float,
) -> dict[str, NeighborScores]:
    """Scores of the sensed vehicles ``scored`` from their histories and the ego's.

    ``hist`` maps every vehicle id (and ``"ego"``) to rows ``[t, x_front, y, v]``, ``sizes`` to
    (length, width) [m]. The planner endpoint scores through the same function
    (:func:`analysis.navigation.scores.scores_from_histories`), so equal histories give
    equal scores.
    """
    got = scores_from_histories(
        fit,
        [np.array(hist[v]) for v in scored],
        ego=np.array(hist["ego"]),
        lane_width=lane_width,
        lanes=lanes,
        lengths=[sizes[v][0] for v in scored],
        widths=[sizes[v][1] for v in scored],
        ego_length=sizes["ego"][0],
        ego_width=sizes["ego"][1],
        reference_window_s=window_s,
    )
    return dict(zip(scored, got, strict=True))


def type_scores(fit: Fit) -> dict[str, NeighborScores]:
    """Median model scores per SUMO driver type over 15-s windows of reference traffic
    (:func:`_reference_traffic`; features of the fit's own feature set)."""
    key = id(fit)
    if key not in _TYPE_SCORES:
        from analysis.keys import ATTENTION_KEYS

        tables = [
            _window_scores(fit, tracks, kinds[["vehicle_id", "driver_type"]])
            for tracks, kinds in _reference_traffic()
        ]
        # each type from the first traffic that has it: the sample's four types as always
        seen: set[str] = set()
        parts = []
        for table in tables:
            part = table[~table["driver_type"].isin(seen)]
            seen |= set(part["driver_type"])
            parts.append(part)
        med = pd.concat(parts).drop(columns="vehicle_id").groupby("driver_type").median()
        _TYPE_SCORES[key] = {
            str(t): NeighborScores(
                s_tdbm=float(r["s_tdbm"]),
                attention=tuple(float(r[k]) for k in ATTENTION_KEYS),  # type: ignore[arg-type]
                source="by-type",
            )
            for t, r in med.iterrows()
        }
    return _TYPE_SCORES[key]


def _window_scores(fit: Fit, tracks: Any, kinds: pd.DataFrame) -> pd.DataFrame:
    """The fit's S_TDBM and attentions of every 15-s window of ``tracks``, with the types."""
    from analysis.features import compute_features
    from analysis.keys import ATTENTION_KEYS
    from analysis.mapping import predict

    feats = compute_features(
        tracks, window_s=15.0, feature_set=getattr(fit, "feature_set", "paper")
    )
    pred = predict(fit, feats)
    table = pd.DataFrame(
        {"vehicle_id": feats["vehicle_id"].to_numpy(), "s_tdbm": np.asarray(pred.s_tdbm)}
    )
    for k in ATTENTION_KEYS:
        table[k] = pred.attention[k].to_numpy()
    return table.merge(kinds, on="vehicle_id")


@lru_cache(maxsize=1)
def _reference_traffic() -> tuple[tuple[Any, pd.DataFrame], ...]:
    """Where the oracle's per-type scores come from: the committed sample (the four original
    types) and, for the behaviour types it lacks, a seeded run of the study mix (4 min, 3 lanes,
    1,000 veh/h/lane; simulated once per process, about 8 s)."""
    from analysis.readers import read_tracks
    from analysis.simulation import (
        SAMPLE_TRAFFIC,
        SAMPLE_TRAFFIC_TYPES,
        FreewayLayout,
        read_driver_types,
        simulate_traffic,
    )
    from analysis.simulation.drivers import STUDY_MIX

    sample = (read_tracks(SAMPLE_TRAFFIC)[0], read_driver_types(SAMPLE_TRAFFIC_TYPES))
    study = simulate_traffic(
        minutes=4.0, layout=FreewayLayout(lanes=3), demand_vphpl=1000.0, mix=dict(STUDY_MIX),
        seed=0,
    )  # fmt: skip
    return sample, (study.tracks, study.vehicles)


@dataclass
class Frame:
    """What one step looked like (for the clip): road-frame centres [m], headings [rad]."""

    t: float
    ego: tuple[float, float, float, float]  # x, y, heading, speed
    ids: list[str]
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    vtype: list[str]
    risk: np.ndarray  # ρ of each vehicle (NaN: not scored)
    place_w: np.ndarray  # (n, 3) ρ·B_r weights used by the cost map
    far_w: np.ndarray  # (n,)
    routes: dict[str, tuple[np.ndarray, np.ndarray]]  # cost -> best candidate (x, y)


@dataclass
class Observation:
    """Every vehicle but the ego at one step, road frame: centres [m], headings [rad]
    (0 along the road, positive towards +y), speeds [m/s], sizes [m]; ``x_front`` [m]."""

    ids: list[str]
    x: np.ndarray
    y: np.ndarray
    x_front: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray


class Controller:
    """Reads the scene, keeps the histories, plans and moves the ego; feeds the metrics.

    Parameters
    ----------
    cfg : EpisodeConfig
    planner : PlannerConfig
        The policy's planner settings (:func:`.config.planner_config`).
    geometry : SumoRoad
        The scenario's road (SUMO <-> road frame).
    road : PlannerRoad
    fit : analysis.mapping.Fit
        The model of ``tdbm-online`` / ``tdbm-oracle`` (and of the recorded clip's scores).
    dt : float
        Step [s].
    """

    def __init__(
        self,
        cfg: EpisodeConfig,
        planner: PlannerConfig,
        geometry: SumoRoad,
        road: PlannerRoad,
        fit: Fit,
        dt: float,
        v_desired: float,
    ) -> None:
        self.cfg = cfg
        self.planner = planner
        self.geometry = geometry
        self.road = road
        self.fit = fit
        self.dt = dt
        self.v_desired = v_desired
        self.types: dict[str, str] = {}
        self.sizes: dict[str, tuple[float, float]] = {}
        self.hist: dict[str, deque[tuple[float, float, float, float]]] = {}
        self.window = int(round(cfg.score_window_s / dt))
        self.scores: dict[str, NeighborScores] = {}
        self.metrics = MetricsAccumulator(
            dt=dt, lane_width=road.lane_width, lanes=road.lanes, params=cfg.metrics
        )
        self.frames: list[Frame] = []
        self.ego: Ego | None = None
        self.target_lane = cfg.ego_lane
        self.k = 0
        self.t0 = 0.0
        self.obs: Observation | None = None
        #: last time [s] the ego was closer than the RSS distance behind each vehicle
        self.rss_short_at: dict[str, float] = {}
        #: identification rows (t [s], history [s], vehicle, S_TDBM, high-risk type?)
        self.identification: list[tuple[float, float, str, float, bool]] = []

    # --- reading the scene --------------------------------------------------------------------
    def observe(self, ls: Any, t: float) -> Observation:
        """Every other vehicle from the subscriptions; appends every history (ego's too)."""
        from libsumo import constants as tc

        res = ls.vehicle.getAllSubscriptionResults()
        ids = [v for v in res if v != "ego"]
        for v in res:  # type and size once per vehicle, at first sight
            if v not in self.types:
                # SUMO names a vehicle's own copy of its type "type@vehicle" once a command
                # changed one of its parameters (the behaviour controller does): the type is
                # the part before "@"
                self.types[v] = ls.vehicle.getTypeID(v).split("@")[0]
                self.sizes[v] = (ls.vehicle.getLength(v), ls.vehicle.getWidth(v))
        every = [*ids, "ego"] if "ego" in res else ids
        pos = np.array([res[v][tc.VAR_POSITION] for v in every], dtype=float).reshape(-1, 2)
        ang = np.array([res[v][tc.VAR_ANGLE] for v in every], dtype=float)
        spd = np.array([res[v][tc.VAR_SPEED] for v in every], dtype=float)
        ln = np.array([self.sizes[v][0] for v in every])
        wd = np.array([self.sizes[v][1] for v in every])
        xf, yc, _ = sumo_to_road(pos[:, 0], pos[:, 1], ang, ln, self.geometry)
        # SUMO's angle is clockwise from north; the road frame's heading is positive towards
        # +y (to the right of travel), i.e. clockwise as well
        psi = np.radians(ang - self.geometry.angle_deg)
        xc, _ = front_to_centre(xf, np.zeros_like(xf), ln, psi)
        for i, v in enumerate(every):  # per-vehicle ring buffers of [t, x_front, y, v]
            if v == "ego" and self.ego is not None:
                continue  # the planner's own state is the ego's history (below)
            self.hist.setdefault(v, deque(maxlen=self.window)).append(
                (t, float(xf[i]), float(yc[i]), float(spd[i]))
            )
        if self.ego is not None:
            e = self.ego
            fx, _ = centre_to_front(e.x, e.y, e.length, e.heading)
            self.hist.setdefault("ego", deque(maxlen=self.window)).append(
                (t, float(fx), e.y, e.speed)
            )
        n = len(ids)
        obs = Observation(
            ids=ids, x=xc[:n], y=yc[:n], x_front=xf[:n], heading=psi[:n], speed=spd[:n],
            length=ln[:n], width=wd[:n],
        )  # fmt: skip
        self.obs = obs
        self._ego_sumo = (
            (float(xc[n]), float(yc[n]), float(psi[n]), float(spd[n])) if "ego" in res else None
        )
        return obs

    def vehicle_state(self, vid: str) -> tuple[float, int, float]:
        """(front x [m], lane, length [m]) of a vehicle in the last observation."""
        assert self.obs is not None
        i = self.obs.ids.index(vid)
        lane = int(self.road.lane_of(self.obs.y[i]))
        return float(self.obs.x_front[i]), lane, float(self.obs.length[i])

    def vehicle_y(self, vid: str) -> float:
        """Centre ``y`` [m] of a vehicle in the last observation."""
        assert self.obs is not None
        return float(self.obs.y[self.obs.ids.index(vid)])

    def ego_state(self) -> tuple[float, int, float]:
        """(front x [m], lane, speed [m/s]) of the ego now."""
        if self.ego is not None:
            e = self.ego
            x, y, v = float(centre_to_front(e.x, e.y, e.length, e.heading)[0]), e.y, e.speed
        else:
            assert self._ego_sumo is not None
            x, y, _, v = self._ego_sumo
            x = float(centre_to_front(x, y, self.sizes["ego"][0], 0.0)[0])
        return x, int(self.road.lane_of(y)), v

    # --- taking over --------------------------------------------------------------------------
    def take_over(self, ls: Any, t: float) -> None:
        """The planner drives the ego from now on (SUMO's safety and lane changes off)."""
        assert self._ego_sumo is not None
        x, y, psi, v = self._ego_sumo
        el, ew = self.sizes["ego"]
        ls.vehicle.setSpeedMode("ego", 0)
        ls.vehicle.setLaneChangeMode("ego", 0)
        ls.vehicle.setMaxSpeed("ego", 1.5 * self.v_desired)  # the planner's own cap applies
        lane = int(self.road.lane_of(y))
        self.ego = Ego(
            x=x, y=y, speed=v, heading=psi, lane=lane, desired_speed=self.v_desired,
            length=el, width=ew,
        )  # fmt: skip
        # The lane the ego is committed to: candidates are sampled around it and pay the
        # lane-change cost only for leaving it, so a started change is continued rather than
        # re-decided every 0.1 s (without this the ego dithers between two lanes).
        self.target_lane = lane
        self.t0 = t

    # --- scores ------------------------------------------------------------------------------
    def _scores(self, near_ids: list[str], online_now: bool) -> None:
        mode = self.cfg.scores
        if mode == "by-type" or (mode == "none" and self.cfg.record):
            by_type = type_scores(self.fit)
            for v in near_ids:
                if self.types.get(v) in by_type:
                    self.scores[v] = by_type[self.types[v]]
        elif mode == "online" and online_now:
            need = self.cfg.min_history_s / self.dt
            scored = [v for v in near_ids if len(self.hist[v]) >= need]
            if scored:
                try:
                    got = online_scores(
                        self.fit, self.hist, self.sizes, scored,
                        lane_width=self.road.lane_width, lanes=self.road.lanes,
                        window_s=self.cfg.score_window_s,
                    )  # fmt: skip
                    self.scores.update(got)
                except ScoreError:
                    pass  # keep the previous scores; new vehicles stay neutral

    def _identify(self, t: float, near_ids: list[str]) -> None:
        """Score every sensed vehicle from its last ``h`` seconds alone, for each ``h``
        (:mod:`analysis.navigation.identification`); the planner never sees these scores."""
        from analysis.navigation.identification import HISTORY_S

        for h in HISTORY_S:
            n = int(round(h / self.dt))
            scored = [v for v in near_ids if len(self.hist[v]) >= n]
            if not scored or len(self.hist["ego"]) < 2:
                continue
            sliced = {v: list(self.hist[v])[-n:] for v in (*scored, "ego")}
            try:
                got = online_scores(
                    self.fit, sliced, self.sizes, scored,
                    lane_width=self.road.lane_width, lanes=self.road.lanes,
                    window_s=self.cfg.score_window_s,
                )  # fmt: skip
            except ScoreError:
                continue
            for v in scored:
                hr = self.types.get(v, "") in HIGH_RISK_TYPES
                self.identification.append((t, h, v, float(got[v].s_tdbm), hr))

    # --- one planner step ---------------------------------------------------------------------
    def step(self, ls: Any, t: float) -> None:
        """Plan from the last observation, measure, and move the ego for the next step."""
        cfg, obs, ego = self.cfg, self.obs, self.ego
        assert obs is not None and ego is not None
        near = self._sensed(obs, ego)
        near_ids = [obs.ids[i] for i in near]
        every = max(1, int(round(cfg.score_every_s / self.dt)))
        self._scores(near_ids, self.k % every == 0)
        if cfg.identify and self.k % max(1, int(round(cfg.identify_every_s / self.dt))) == 0:
            self._identify(t, near_ids)
        nbrs = self._neighbors(obs, near, near_ids)
        ego = replace(ego, lane=self.target_lane)
        scene = Scene(road=self.road, ego=ego, neighbors=nbrs, horizon_s=cfg.horizon_s, dt=self.dt)
        # a recorded episode (the clip) also evaluates the other cost, to draw both routes
        costs = ("tdbm", "autonovi") if cfg.record else (cfg.cost,)
        ev = evaluate(scene, policies=costs, config=self.planner)
        b = ev.best[cfg.cost]
        self.target_lane = int(ev.candidates.end_lane[b])
        self._measure(t, ego, near, near_ids, ev)
        if cfg.record:
            self._record(t, ego, near, near_ids, nbrs, ev)
        self._act(ls, ev.candidates.states, b, ego)
        self.k += 1

    def _sensed(self, obs: Observation, ego: Ego) -> np.ndarray:
        """Indices of the neighbours the planner sees: within the sensing range along the
        road, the ``max_neighbors`` nearest, nearest first."""
        cfg = self.cfg
        near = np.flatnonzero(np.abs(obs.x - ego.x) <= cfg.sensing_range_m)
        near = near[np.argsort(np.hypot(obs.x[near] - ego.x, obs.y[near] - ego.y))][
            : cfg.max_neighbors
        ]
        return near

    def _neighbors(self, obs: Observation, near: np.ndarray, near_ids: list[str]) -> list[Neighbor]:
        """The planner's neighbours: observed state, observed acceleration and the policy's
        scores (neutral for ``tdbm-blind`` and for vehicles not scored yet)."""
        neutral = self.cfg.scores == "neutral"
        acc = observed_acceleration([np.asarray(self.hist[v]) for v in near_ids],
                                    self.planner.safety)  # fmt: skip
        return [
            Neighbor(
                id=obs.ids[i], x=float(obs.x[i]), y=float(obs.y[i]), speed=float(obs.speed[i]),
                heading=float(obs.heading[i]), length=float(obs.length[i]),
                width=float(obs.width[i]),
                scores=NEUTRAL if neutral else self.scores.get(obs.ids[i], NEUTRAL),
                accel=float(a),
            )
            for i, a in zip(near, acc, strict=True)
        ]  # fmt: skip

    def _measure(
        self, t: float, ego: Ego, near: np.ndarray, near_ids: list[str], ev: Evaluation
    ) -> None:
        """The metrics at time ``t``: conflicts, contacts (and whose fault), the safety layer."""
        cfg, obs = self.cfg, self.obs
        assert obs is not None
        hr = np.array([self.types.get(v, "") in HIGH_RISK_TYPES for v in near_ids], dtype=bool)
        touching = (
            rectangles_overlap(
                (ego.x, ego.y, ego.heading, ego.length, ego.width),
                obs.x[near], obs.y[near], obs.heading[near], obs.length[near], obs.width[near],
            )
            if len(near)
            else np.zeros(0, dtype=bool)
        )  # fmt: skip
        hit = bool(touching.any())
        conf = step_conflicts(
            (ego.x, ego.y, ego.speed, ego.length, ego.width),
            obs.x[near], obs.y[near], obs.speed[near], obs.length[near], obs.width[near], hr,
            lateral_scale=cfg.metrics.lateral_scale, overlap=hit,
        )  # fmt: skip
        for v in ev.rss_violated:
            self.rss_short_at[v] = t
        conf = replace(
            conf,
            at_fault=hit and self._at_fault(t, ego, near[touching]),
            emergency=ev.emergency,
            overridden=ev.safety[cfg.cost].overridden,
            rss_short=bool(ev.rss_violated),
        )
        self.metrics.add((ego.x, ego.y, ego.heading, ego.speed), conf)

    def _act(self, ls: Any, st: Rollout, b: int, ego: Ego) -> None:
        """Move the ego to candidate ``b``'s next state, in the planner and in SUMO."""
        self.ego = Ego(
            x=float(st.x[b, 1]), y=float(st.y[b, 1]), speed=float(st.v[b, 1]),
            heading=float(st.psi[b, 1]), accel=float(st.accel[b, 0]),
            steer=float(st.steer[b, 0]), desired_speed=self.v_desired,
            length=ego.length, width=ego.width,
        )  # fmt: skip
        e = self.ego
        # the road frame's heading is positive to the right; road_to_sumo's to the left
        front_x, _ = centre_to_front(e.x, e.y, e.length, e.heading)
        fx, fy, ang = road_to_sumo(
            np.array([front_x]), np.array([e.y]), -e.heading, e.length, self.geometry
        )
        ls.vehicle.moveToXY("ego", "", -1, float(np.ravel(fx)[0]), float(np.ravel(fy)[0]),
                        angle=float(np.ravel(ang)[0]),
                            keepRoute=2)  # fmt: skip
        ls.vehicle.setSpeed("ego", e.speed)

    def _at_fault(self, t: float, ego: Ego, touching: np.ndarray) -> bool:
        """Whether any contact now is the ego's doing (:func:`.metrics.contact_at_fault`)."""
        obs = self.obs
        assert obs is not None
        ego_hist = np.asarray(self.hist.get("ego", ()), dtype=float).reshape(-1, 4)
        recent = ego_hist[ego_hist[:, 0] >= t - 2.0] if len(ego_hist) else ego_hist
        lanes = np.asarray(self.road.lane_of(np.r_[recent[:, 2], ego.y]))
        cut_in = bool(np.unique(lanes).size > 1)  # the ego changed lane in the last 2 s
        e = (ego.x, ego.y, ego.speed * np.sin(ego.heading), ego.length, ego.width)
        for i in touching:
            vid = obs.ids[i]
            o = (float(obs.x[i]), float(obs.y[i]), float(obs.speed[i] * np.sin(obs.heading[i])),
                 float(obs.length[i]), float(obs.width[i]))  # fmt: skip
            short = t - self.rss_short_at.get(vid, -np.inf) <= 1.0
            if contact_at_fault(e, o, ego_cut_in=cut_in, ego_rss_short=short):
                return True
        return False

    def _record(self, t: float, ego: Ego, near: np.ndarray, near_ids: list[str],
                nbrs: list[Neighbor], ev: Evaluation) -> None:  # fmt: skip
        obs = self.obs
        assert obs is not None
        prox = self.planner.proximity
        rho = np.array(
            [np.nan if nb.scores is NEUTRAL else float(ev.risk[j]) for j, nb in enumerate(nbrs)]
        )
        att = attention_weight(ev.attention)
        rk = risk_weight(ev.s_tdbm, prox.risk_scale)
        st = ev.candidates.states
        self.frames.append(
            Frame(
                t=t - self.t0, ego=(ego.x, ego.y, ego.heading, ego.speed), ids=near_ids,
                x=obs.x[near], y=obs.y[near], heading=obs.heading[near], speed=obs.speed[near],
                length=obs.length[near], width=obs.width[near],
                vtype=[self.types.get(v, "") for v in near_ids], risk=rho,
                place_w=rk[:, None] * att[:, :3], far_w=rk * att[:, 3],
                routes={p: (st.x[ev.best[p]].copy(), st.y[ev.best[p]].copy()) for p in ev.best},
            )
        )  # fmt: skip
