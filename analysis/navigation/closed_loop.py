"""Closed-loop comparison of the AutonoVi and TDBM proximity costs in SUMO (paper §V, DESIGN §7).

One *episode* = one situation × one policy × one seed on the freeway of
:mod:`analysis.simulation` (3 lanes, the heterogeneous driver types of the sample traffic):

1. SUMO runs the ambient traffic (Poisson flows of the default mix, seeded) for ``warmup_s``.
2. The scene is placed deliberately, so the situation reliably arises: the road around the
   ego's insertion point is cleared, then the ego and the situation's vehicles are inserted:

   (a) ``weaver``   a weaving or aggressive car (by seed) 15–25 m ahead in the ego's lane,
                    capped at 90 % of the ego's desired speed, so the ego keeps catching up;
   (b) ``tailgater`` an aggressive car 8–12 m behind in the ego's lane that does not change
                    lanes (``laneChangeMode 0``): it stays on the ego's bumper until the ego
                    gives way;
   (c) ``dense``    a slow car (15 m/s) 50–70 m ahead in *every* lane; one of them, in a lane
                    drawn by seed, is weaving, the others careful: every lane is slow, the
                    choice is whom to follow.

   Ambient traffic, gaps, the risky car's type/lane and SUMO's driver randomness vary per seed.
   SUMO then drives the ego itself for ``preroll_s`` (so neighbours have histories and the
   situation settles) before the planner takes over.
3. The planner drives the ego every step (0.1 s): it reads every vehicle within the sensing
   range, predicts them at constant velocity, evaluates the candidates and moves the ego to
   the best candidate's next state with ``vehicle.moveToXY`` (``keepRoute=2``) and
   ``setSpeed``; SUMO's own safety checks and lane changing are off for the ego
   (``speedMode 0``, ``laneChangeMode 0``), so only the planner keeps it safe.
4. Neighbours' TDBM scores are computed online every ``score_every_s`` from the last
   ``score_window_s`` seconds of every sensed vehicle's track, run through
   :func:`analysis.features.compute_features` and the mapping (``paper-2018`` by default).
   Vehicles seen for less than ``min_history_s`` get neutral scores (S = 0, attention 0).

Metrics per episode (high-risk = ground-truth SUMO type ``aggressive`` or ``weaving``):
collisions (rectangle overlaps of the ego with any vehicle, counted as events), time within
``d_t`` (effective distance of :mod:`.costs`) of a high-risk driver, minimum same-lane gap and
time-to-collision to them, mean speed, lane changes of the ego.

``libsumo`` is imported inside the functions that run SUMO (the ``sim`` extra).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.navigation.costs import effective_distance
from analysis.navigation.planner import (
    POLICIES,
    Ego,
    Neighbor,
    PlannerConfig,
    PlannerRoad,
    Scene,
    evaluate,
)
from analysis.navigation.scores import NeighborScores, ScoreError, scores_from_histories

__all__ = [
    "HIGH_RISK_TYPES",
    "SITUATIONS",
    "EpisodeConfig",
    "EpisodeResult",
    "Frame",
    "run_comparison",
    "run_episode",
    "summarise",
    "summary_markdown",
    "type_scores",
]

#: Situations of DESIGN §7 by key.
SITUATIONS: dict[str, str] = {
    "a": "weaving/aggressive car ahead in the ego's lane",
    "b": "aggressive tailgater behind the ego",
    "c": "dense slow traffic in every lane, one risky leader",
}

#: Ground-truth driver types counted as high-risk in the metrics.
HIGH_RISK_TYPES: frozenset[str] = frozenset({"aggressive", "weaving"})

NEUTRAL = NeighborScores(s_tdbm=0.0, attention=(0.0, 0.0, 0.0, 0.0), source="neutral")


@dataclass(frozen=True)
class EpisodeConfig:
    """One closed-loop episode.

    Attributes
    ----------
    situation : {"a", "b", "c"}
    policy : {"tdbm", "autonovi"}
        The cost that drives the ego.
    seed : int
    duration_s : float
        Controlled time after the scene is placed [s].
    warmup_s : float
        Ambient traffic before the scene is placed [s].
    preroll_s : float
        After placing the scene, SUMO itself drives the ego (in its lane) for this long before
        the planner takes over [s], so every neighbour has a track history to be scored from
        and the situation has settled (the tailgater has closed in, the queue has formed).
    lanes : int
    demand_vphpl : float
        Ambient demand [veh/h/lane].
    ego_x_m : float
        Where the ego is inserted, along the section [m].
    ego_lane : int
        Ego's lane at insertion (1 = leftmost).
    sensing_range_m : float
        Vehicles within ±this distance along the road are neighbours [m].
    max_neighbors : int
        At most this many nearest neighbours go into a scene.
    score_window_s, score_every_s, min_history_s : float
        Online scoring window, period and the least history scored [s].
    scores : {"online", "by-type"}
        ``online``: each neighbour's own last ``score_window_s`` seconds through the features
        and the model (DESIGN §7). ``by-type``: every vehicle of a SUMO driver type gets the
        model's median scores over the 15-s windows of that type in the sample traffic
        (:func:`type_scores`): the same model, without the noise of short online histories.
    record : bool
        Keep per-step frames (for the rendered clip).
    """

    situation: str
    policy: str
    seed: int
    duration_s: float = 30.0
    warmup_s: float = 40.0
    preroll_s: float = 10.0
    lanes: int = 3
    demand_vphpl: float = 800.0
    ego_x_m: float = 300.0
    ego_lane: int = 2
    sensing_range_m: float = 120.0
    max_neighbors: int = 30
    score_window_s: float = 15.0
    score_every_s: float = 1.0
    min_history_s: float = 2.0
    scores: str = "online"
    record: bool = False

    def __post_init__(self) -> None:
        if self.situation not in SITUATIONS:
            raise ValueError(
                f"situation must be one of {sorted(SITUATIONS)}; got {self.situation!r}"
            )
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}; got {self.policy!r}")
        if self.scores not in ("online", "by-type"):
            raise ValueError(f"scores must be 'online' or 'by-type'; got {self.scores!r}")
        if not 1 <= self.ego_lane <= self.lanes:
            raise ValueError(f"ego_lane must be in 1..{self.lanes}; got {self.ego_lane}")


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
    routes: dict[str, tuple[np.ndarray, np.ndarray]]  # policy -> best candidate (x, y)


@dataclass
class EpisodeResult:
    """Metrics of one episode (``metrics``) and, when recorded, its frames."""

    config: EpisodeConfig
    metrics: dict[str, float]
    frames: list[Frame] = field(default_factory=list)


_TYPE_SCORES: dict[int, dict[str, NeighborScores]] = {}


def online_scores(
    fit: Any,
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


def type_scores(fit: Any) -> dict[str, NeighborScores]:
    """Median model scores per SUMO driver type over the sample traffic's 15-s windows."""
    key = id(fit)
    if key not in _TYPE_SCORES:
        from analysis.features import compute_features
        from analysis.keys import ATTENTION_KEYS
        from analysis.mapping import predict
        from analysis.readers import read_tracks
        from analysis.simulation import SAMPLE_TRAFFIC, SAMPLE_TRAFFIC_TYPES, read_driver_types

        tracks = read_tracks(SAMPLE_TRAFFIC)[0]
        feats = compute_features(tracks, window_s=15.0)
        pred = predict(fit, feats)
        table = pd.DataFrame(
            {"vehicle_id": feats["vehicle_id"].to_numpy(), "s_tdbm": np.asarray(pred.s_tdbm)}
        )
        for k in ATTENTION_KEYS:
            table[k] = pred.attention[k].to_numpy()
        kinds = read_driver_types(SAMPLE_TRAFFIC_TYPES)[["vehicle_id", "driver_type"]]
        med = table.merge(kinds, on="vehicle_id").groupby("driver_type").median()
        _TYPE_SCORES[key] = {
            str(t): NeighborScores(
                s_tdbm=float(r["s_tdbm"]),
                attention=tuple(float(r[k]) for k in ATTENTION_KEYS),  # type: ignore[arg-type]
                source="by-type",
            )
            for t, r in med.iterrows()
        }
    return _TYPE_SCORES[key]


def _libsumo() -> Any:
    try:
        import libsumo
    except ImportError as err:
        from analysis.simulation import SimulationError

        raise SimulationError(
            f"libsumo is not importable ({err}); install the `sim` extra (pip install -e '.[sim]')"
        ) from None
    return libsumo


def _overlaps(
    ex: float, ey: float, epsi: float, el: float, ew: float, nx, ny, npsi, nl, nw
) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Exact rectangle overlap (separating axes) of the ego against ``n`` vehicles."""
    axes = []
    for psi in (np.full_like(nx, epsi), npsi):
        axes.append((np.cos(psi), np.sin(psi)))
        axes.append((-np.sin(psi), np.cos(psi)))
    dx, dy = nx - ex, ny - ey
    sep = np.zeros(nx.shape, dtype=bool)
    ce, se = math.cos(epsi), math.sin(epsi)
    cn, sn = np.cos(npsi), np.sin(npsi)
    for ax, ay in axes:
        centre = np.abs(dx * ax + dy * ay)
        r_e = el / 2 * np.abs(ce * ax + se * ay) + ew / 2 * np.abs(-se * ax + ce * ay)
        r_n = nl / 2 * np.abs(cn * ax + sn * ay) + nw / 2 * np.abs(-sn * ax + cn * ay)
        sep |= centre > r_e + r_n
    return ~sep


def _place_scene(
    ls: Any, cfg: EpisodeConfig, rng: np.random.Generator, speed: float
) -> dict[str, str]:
    """Clear the road around the ego's insertion point and insert the ego and the situation's
    vehicles; returns {vehicle id: driver type} of the placed vehicles."""
    lanes = cfg.lanes
    x0 = cfg.ego_x_m
    for v in ls.vehicle.getIDList():
        x, _ = ls.vehicle.getPosition(v)
        if x0 - 100.0 <= x <= x0 + 70.0:
            ls.vehicle.remove(v)
    ls.route.add("from_section", ["section", "exit"])
    placed: dict[str, str] = {}

    def add(vid: str, vtype: str, lane: int, x: float, v: float) -> None:
        ls.vehicle.add(
            vid,
            "from_section",
            typeID=vtype,
            depart="now",
            departLane=str(lanes - lane),
            departPos=f"{x:.2f}",
            departSpeed=f"{v:.2f}",
        )
        placed[vid] = vtype

    if cfg.situation == "a":
        kind = "weaving" if rng.random() < 0.5 else "aggressive"
        add("risky", kind, cfg.ego_lane, x0 + 25.0, speed * 0.9)
    elif cfg.situation == "b":
        add("risky", "aggressive", cfg.ego_lane, x0 - 15.0, speed)
    else:
        risky_lane = int(rng.integers(1, lanes + 1))
        for lane in range(1, lanes + 1):
            kind = "weaving" if lane == risky_lane else "careful"
            vid = "risky" if lane == risky_lane else f"slow{lane}"
            add(vid, kind, lane, x0 + rng.uniform(30.0, 45.0), 15.0)
    # the ego goes in last, well behind; run_episode then puts it exactly where it belongs
    add("ego", "ego", cfg.ego_lane, x0 - 80.0, speed)
    return placed


def _after_insertion(ls: Any, cfg: EpisodeConfig, speed: float) -> None:
    ls.vehicle.setSpeedMode("ego", 0)
    ls.vehicle.setLaneChangeMode("ego", 0)
    if cfg.situation == "a":
        ls.vehicle.setMaxSpeed("risky", speed * 0.9)
    elif cfg.situation == "b":
        # a real tailgater: Krauss with a 0.25 s headway and 0.5 m standstill gap keeps ~8 m
        # at freeway speed (the aggressive type's 0.6 s would sit ~18 m back, not tailgating)
        ls.vehicle.setLaneChangeMode("risky", 0)
        ls.vehicle.setTau("risky", 0.25)
        ls.vehicle.setMinGap("risky", 0.5)
    else:
        for v in ls.vehicle.getIDList():
            if v == "risky" or v.startswith("slow"):
                ls.vehicle.setMaxSpeed(v, 15.0)


def run_episode(
    cfg: EpisodeConfig,
    *,
    workdir: str | Path,
    fit: Any = None,
    planner: PlannerConfig = PlannerConfig(),
) -> EpisodeResult:
    """Run one episode in libsumo and measure it (see the module docstring).

    Parameters
    ----------
    cfg : EpisodeConfig
    workdir : path
        Where the scenario files are written (one sub-folder per seed).
    fit : analysis.mapping.Fit, optional
        Model for the online scores; default ``paper_2018()``.
    planner : PlannerConfig

    Raises
    ------
    analysis.simulation.SimulationError
        When SUMO is missing or fails, or the scene could not be placed.
    """
    from analysis.simulation import (
        DRIVER_TYPES,
        FreewayLayout,
        SimulationError,
        WeavingController,
        write_scenario,
    )

    if fit is None:
        from analysis.mapping import paper_2018

        fit = paper_2018()
    ls = _libsumo()
    layout = FreewayLayout(lanes=cfg.lanes, length_m=2500.0)
    # the ego keeps to the speed limit (+5 %), like AutonoVi's traffic rules
    planner = replace(
        planner, bicycle=replace(planner.bicycle, max_speed=1.05 * layout.speed_limit)
    )
    end_s = cfg.warmup_s + cfg.preroll_s + cfg.duration_s + 5.0
    files = write_scenario(
        Path(workdir) / f"seed{cfg.seed}",
        layout=layout,
        demand_vphpl=cfg.demand_vphpl,
        end_s=end_s,
        seed=cfg.seed,
    )
    dt = files.step_s
    lw = layout.lane_width
    road = PlannerRoad(lanes=cfg.lanes, lane_width=lw, speed_limit=layout.speed_limit)
    v_des = layout.speed_limit
    rng = np.random.default_rng([cfg.seed, ord(cfg.situation)])
    window = int(round(cfg.score_window_s / dt))
    prox = planner.proximity
    try:
        ls.start([
            "sumo", "-c", str(files.config), "--seed", str(cfg.seed), "--no-step-log", "true",
            "--no-warnings", "true", "--collision.action", "none",
        ])  # fmt: skip
    except Exception as err:
        raise SimulationError(f"SUMO failed to start on {files.config}: {err}") from None
    types: dict[str, str] = {}
    sizes: dict[str, tuple[float, float]] = {}
    hist: dict[str, deque[tuple[float, float, float, float]]] = {}
    weaver = WeavingController(ls, seed=cfg.seed, step_s=dt)
    frames: list[Frame] = []
    m_time_near = 0.0
    m_time_dt2 = 0.0
    m_min_gap = math.inf
    m_min_ttc = math.inf
    speeds: list[float] = []
    lane_changes = 0
    collisions = 0
    colliding = False
    scores: dict[str, NeighborScores] = {}
    try:
        step = 0

        def advance() -> None:
            nonlocal step
            ls.simulationStep()
            step += 1
            t = step * dt
            for v in ls.simulation.getDepartedIDList():
                tname = ls.vehicle.getTypeID(v)
                types[v] = tname
                sizes[v] = (ls.vehicle.getLength(v), ls.vehicle.getWidth(v))
                weave = DRIVER_TYPES[tname].weave if tname in DRIVER_TYPES else None
                if weave is not None:
                    weaver.add(v, len(types), weave)
            weaver.update(t, set(ls.vehicle.getIDList()))

        while step * dt < cfg.warmup_s - 1e-9:  # ambient traffic only
            advance()
        speed0 = 27.0
        placed = _place_scene(ls, cfg, rng, speed0)
        advance()
        for _ in range(20):  # SUMO inserts when the spot is safe; give it up to 2 s
            missing = [v for v in placed if v not in ls.vehicle.getIDList()]
            if not missing:
                break
            advance()
        missing = [v for v in placed if v not in ls.vehicle.getIDList()]
        if missing:
            raise SimulationError(f"SUMO could not insert {missing} (seed {cfg.seed})")
        _after_insertion(ls, cfg, speed0)
        el, ew = sizes["ego"]
        # SUMO delays an insertion until the spot is safe, so the ego is placed relative to
        # where the situation's vehicles actually are (it is moved by moveToXY from now on).
        front = {v: ls.vehicle.getPosition(v)[0] for v in placed if v != "ego"}
        if cfg.situation == "a":
            ego_x = front["risky"] - sizes["risky"][0] - rng.uniform(15.0, 25.0) - el / 2
        elif cfg.situation == "b":
            ego_x = front["risky"] + rng.uniform(8.0, 12.0) + el / 2
        else:
            rear = min(x - sizes[v][0] for v, x in front.items())
            ego_x = rear - rng.uniform(50.0, 70.0) - el / 2  # 12 m/s faster: room to slow
        # one-off move of the (still SUMO-driven) ego to its place in the scene
        ls.vehicle.moveToXY(
            "ego",
            "",
            -1,
            float(ego_x + el / 2),
            -float(road.lane_centre(cfg.ego_lane)),
            angle=90.0,
            keepRoute=1,
        )
        ls.vehicle.setLaneChangeMode("ego", 0)
        # SUMO derives a moved vehicle's speed from the distance moved in the step (tens of m):
        # pin the speed for that step, then hand it back to SUMO's car following.
        ls.vehicle.setSpeed("ego", speed0)
        advance()
        ls.vehicle.setSpeed("ego", -1)
        # after a moveToXY SUMO no longer applies the lane's speed limit to the ego's own
        # driving (it accelerated past 50 m/s): cap it at the desired speed for the pre-roll
        ls.vehicle.setMaxSpeed("ego", v_des)

        def observe(t: float, ego_state: tuple[float, float, float] | None) -> tuple[Any, ...]:
            """Every other vehicle's centre, heading, speed, size; appends all histories."""
            ids = [v for v in ls.vehicle.getIDList() if v != "ego"]
            pos = np.array([ls.vehicle.getPosition(v) for v in ids]).reshape(-1, 2)
            ang = np.array([ls.vehicle.getAngle(v) for v in ids])
            spd = np.array([ls.vehicle.getSpeed(v) for v in ids])
            ln = np.array([sizes[v][0] for v in ids])
            wd = np.array([sizes[v][1] for v in ids])
            psi = np.radians(ang - 90.0)  # SUMO 90° = +x; clockwise = toward +y (right)
            cx = pos[:, 0] - ln / 2 * np.cos(psi)
            cy = -pos[:, 1] + ln / 2 * np.sin(psi)
            for i, v in enumerate(ids):  # per-vehicle ring buffers of [t, x_front, y, v]
                hist.setdefault(v, deque(maxlen=window)).append((t, pos[i, 0], cy[i], spd[i]))
            if ego_state is None:  # SUMO drives the ego (pre-roll): read it back
                (fx, fy), a = ls.vehicle.getPosition("ego"), ls.vehicle.getAngle("ego")
                h = math.radians(a - 90.0)
                ego_state = (
                    fx - el / 2 * math.cos(h),
                    -fy + el / 2 * math.sin(h),
                    ls.vehicle.getSpeed("ego"),
                )
            ex_, ey_, ev_ = ego_state
            hist.setdefault("ego", deque(maxlen=window)).append((t, ex_ + el / 2, ey_, ev_))
            return ids, cx, cy, psi, spd, ln, wd

        for _ in range(int(round(cfg.preroll_s / dt))):  # SUMO drives the ego meanwhile
            observe(step * dt, None)
            advance()
        (fx, fy), a = ls.vehicle.getPosition("ego"), ls.vehicle.getAngle("ego")
        h = math.radians(a - 90.0)
        ls.vehicle.setSpeedMode("ego", 0)
        ls.vehicle.setMaxSpeed("ego", 1.5 * v_des)  # the planner's own cap applies from now
        ego_y = -fy + el / 2 * math.sin(h)
        lane_now = int(road.lane_of(ego_y))
        ego = Ego(
            x=float(fx - el / 2 * math.cos(h)),
            y=float(ego_y),
            speed=float(ls.vehicle.getSpeed("ego")),
            heading=float(h),
            lane=lane_now,
            desired_speed=v_des,
            length=el,
            width=ew,
        )
        ego_lane = lane_now
        # The lane the ego is committed to: candidates are sampled around it and pay the
        # lane-change cost only for leaving it, so a started change is continued rather than
        # re-decided every 0.1 s (without this the ego dithers between two lanes).
        target_lane = lane_now
        t0 = step * dt
        n_steps = int(round(cfg.duration_s / dt))
        for k in range(n_steps):  # one planner decision per SUMO step: inherently sequential
            t = step * dt
            ids, cx, cy, psi, spd, ln, wd = observe(t, (ego.x, ego.y, ego.speed))
            near = np.flatnonzero(np.abs(cx - ego.x) <= cfg.sensing_range_m)
            near = near[np.argsort(np.hypot(cx[near] - ego.x, cy[near] - ego.y))][
                : cfg.max_neighbors
            ]
            near_ids = [ids[i] for i in near]

            # online scores from the last W seconds (TDBM needs them; recorded runs draw them)
            if cfg.scores == "by-type":
                by_type = type_scores(fit)
                for v in near_ids:
                    if types.get(v) in by_type:
                        scores[v] = by_type[types[v]]
            elif (cfg.policy == "tdbm" or cfg.record) and (
                k == 0 or (k * dt) % cfg.score_every_s < dt / 2
            ):
                scored = [v for v in near_ids if len(hist[v]) * dt >= cfg.min_history_s]
                if scored:
                    try:
                        got = online_scores(
                            fit,
                            hist,
                            sizes,
                            scored,
                            lane_width=lw,
                            lanes=cfg.lanes,
                            window_s=cfg.score_window_s,
                        )
                        scores.update(got)
                    except ScoreError:
                        pass  # keep the previous scores; new vehicles stay neutral
            nbrs = [
                Neighbor(
                    id=ids[i],
                    x=float(cx[i]),
                    y=float(cy[i]),
                    speed=float(spd[i]),
                    heading=float(psi[i]),
                    length=float(ln[i]),
                    width=float(wd[i]),
                    scores=scores.get(ids[i], NEUTRAL),
                )
                for i in near
            ]
            ego = replace(ego, lane=target_lane)
            scene = Scene(road=road, ego=ego, neighbors=nbrs, horizon_s=3.0, dt=dt)
            policies = POLICIES if cfg.record else (cfg.policy,)
            ev = evaluate(scene, policies=policies, config=planner)
            b = ev.best[cfg.policy]
            st = ev.candidates.states
            target_lane = int(ev.candidates.end_lane[b])

            # --- metrics at time t ---------------------------------------------------------
            speeds.append(ego.speed)
            if len(near):
                hit = _overlaps(
                    ego.x,
                    ego.y,
                    ego.heading,
                    el,
                    ew,
                    cx[near],
                    cy[near],
                    psi[near],
                    ln[near],
                    wd[near],
                )
                if hit.any() and not colliding:
                    collisions += 1
                colliding = bool(hit.any())
                risky = np.array([types.get(ids[i], "") in HIGH_RISK_TYPES for i in near])
                if risky.any():
                    r = near[risky]
                    dx, dy = cx[r] - ego.x, cy[r] - ego.y
                    d = effective_distance(dx, dy, prox.lateral_scale)
                    if (d < prox.d_t).any():
                        m_time_near += dt
                    if (d < prox.d_t2).any():
                        m_time_dt2 += dt
                    same = np.abs(dy) < lw / 2
                    if same.any():
                        gap = np.abs(dx[same]) - (el + ln[r][same]) / 2
                        m_min_gap = min(m_min_gap, float(gap.min()))
                        closing = np.where(
                            dx[same] > 0, ego.speed - spd[r][same], spd[r][same] - ego.speed
                        )
                        ok = closing > 0.1
                        if ok.any():
                            ttc = np.maximum(gap[ok], 0.0) / closing[ok]
                            m_min_ttc = min(m_min_ttc, float(ttc.min()))
            if cfg.record:
                rho = np.array(
                    [
                        np.nan if nb.scores is NEUTRAL else float(ev.risk[j])
                        for j, nb in enumerate(nbrs)
                    ]
                )
                from analysis.navigation.costs import attention_weight, risk_weight

                att = attention_weight(ev.attention)
                rk = risk_weight(ev.s_tdbm, prox.risk_scale)
                frames.append(
                    Frame(
                        t=t - t0,
                        ego=(ego.x, ego.y, ego.heading, ego.speed),
                        ids=near_ids,
                        x=cx[near],
                        y=cy[near],
                        heading=psi[near],
                        speed=spd[near],
                        length=ln[near],
                        width=wd[near],
                        vtype=[types.get(v, "") for v in near_ids],
                        risk=rho,
                        place_w=rk[:, None] * att[:, :3],
                        far_w=rk * att[:, 3],
                        routes={
                            p: (st.x[ev.best[p]].copy(), st.y[ev.best[p]].copy()) for p in ev.best
                        },
                    )
                )

            # --- act: move the ego to the chosen candidate's next state ------------------
            nx_, ny_, npsi, nv = st.x[b, 1], st.y[b, 1], st.psi[b, 1], st.v[b, 1]
            ego = Ego(
                x=float(nx_),
                y=float(ny_),
                speed=float(nv),
                heading=float(npsi),
                accel=float(st.accel[b, 0]),
                steer=float(st.steer[b, 0]),
                desired_speed=v_des,
                length=el,
                width=ew,
            )
            new_lane = int(road.lane_of(ego.y))
            if new_lane != ego_lane and abs(ego.y - float(road.lane_centre(new_lane))) < lw / 4:
                lane_changes += 1  # counted once the centre is well inside the new lane
                ego_lane = new_lane
            fxe = ego.x + el / 2 * math.cos(ego.heading)
            fye = -(ego.y + el / 2 * math.sin(ego.heading))
            ls.vehicle.moveToXY(
                "ego", "", -1, fxe, fye, angle=90.0 + math.degrees(ego.heading), keepRoute=2
            )
            ls.vehicle.setSpeed("ego", ego.speed)
            advance()
            if "ego" not in ls.vehicle.getIDList():
                raise SimulationError(f"the ego left the simulation at t = {step * dt:.1f} s")
    except SimulationError:
        raise
    except Exception as err:  # libsumo's TraCIException / FatalSumoError
        raise SimulationError(f"SUMO failed in episode {cfg}: {err}") from None
    finally:
        ls.close()
    metrics = {
        "collisions": float(collisions),
        "time_near_high_risk_s": round(m_time_near, 3),
        "time_within_dt2_high_risk_s": round(m_time_dt2, 3),
        "min_gap_high_risk_m": m_min_gap if math.isfinite(m_min_gap) else float("nan"),
        "min_ttc_high_risk_s": m_min_ttc if math.isfinite(m_min_ttc) else float("nan"),
        "mean_speed_mps": float(np.mean(speeds)) if speeds else float("nan"),
        "lane_changes": float(lane_changes),
    }
    return EpisodeResult(config=cfg, metrics=metrics, frames=frames)


def run_comparison(
    situations: Sequence[str],
    policies: Sequence[str],
    seeds: Iterable[int],
    *,
    workdir: str | Path,
    duration_s: float = 30.0,
    scores: str = "online",
    fit: Any = None,
    progress: Callable[[EpisodeResult], None] | None = None,
) -> pd.DataFrame:
    """Every situation × policy × seed; one row per episode (config fields + metrics)."""
    rows = []
    seeds = list(seeds)
    for sit in situations:  # episodes are whole SUMO runs; libsumo allows one per process
        for seed in seeds:
            for pol in policies:
                cfg = EpisodeConfig(
                    situation=sit, policy=pol, seed=seed, duration_s=duration_s, scores=scores
                )
                res = run_episode(cfg, workdir=workdir, fit=fit)
                rows.append(
                    {**{k: v for k, v in asdict(cfg).items() if k != "record"}, **res.metrics}
                )
                if progress is not None:
                    progress(res)
    return pd.DataFrame(rows)


def summarise(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per situation × policy over seeds: sums, means and the worst case of the metrics."""
    g = episodes.groupby(["situation", "policy"], sort=True)
    out = pd.DataFrame(
        {
            "seeds": g["seed"].nunique(),
            "collisions": g["collisions"].sum(),
            "episodes_with_collision": g["collisions"].apply(lambda c: int((c > 0).sum())),
            "time_near_high_risk_s_mean": g["time_near_high_risk_s"].mean(),
            "time_near_high_risk_s_sd": g["time_near_high_risk_s"].std(ddof=1),
            "time_within_dt2_high_risk_s_mean": g["time_within_dt2_high_risk_s"].mean(),
            "min_gap_high_risk_m_mean": g["min_gap_high_risk_m"].mean(),
            "min_gap_high_risk_m_min": g["min_gap_high_risk_m"].min(),
            "min_ttc_high_risk_s_median": g["min_ttc_high_risk_s"].median(),
            "min_ttc_high_risk_s_min": g["min_ttc_high_risk_s"].min(),
            "mean_speed_mps": g["mean_speed_mps"].mean(),
            "lane_changes_mean": g["lane_changes"].mean(),
        }
    )
    return out.reset_index()


def summary_markdown(summary: pd.DataFrame) -> str:
    """The summary as a Markdown table (NaN shown as —)."""

    def f(v: Any, nd: int = 2) -> str:
        if isinstance(v, float | np.floating):
            return "—" if not np.isfinite(v) else f"{v:.{nd}f}"
        return str(v)

    head = (
        "| situation | policy | seeds | collisions (episodes) | time within d_t of high-risk "
        "[s] mean ± sd | within d_t2 [s] | min gap to high-risk [m] mean / min | "
        "min TTC to high-risk [s] median / min | mean speed [m/s] | lane changes |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for _, r in summary.iterrows():
        lines.append(
            f"| {r['situation']} | {r['policy']} | {r['seeds']} | "
            f"{int(r['collisions'])} ({int(r['episodes_with_collision'])}) | "
            f"{f(r['time_near_high_risk_s_mean'], 1)} ± {f(r['time_near_high_risk_s_sd'], 1)} | "
            f"{f(r['time_within_dt2_high_risk_s_mean'], 1)} | "
            f"{f(r['min_gap_high_risk_m_mean'], 1)} / {f(r['min_gap_high_risk_m_min'], 1)} | "
            f"{f(r['min_ttc_high_risk_s_median'], 1)} / {f(r['min_ttc_high_risk_s_min'], 1)} | "
            f"{f(r['mean_speed_mps'], 1)} | {f(r['lane_changes_mean'], 2)} |"
        )
    return head + "\n".join(lines) + "\n"
