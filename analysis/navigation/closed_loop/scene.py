"""Scene placement and the situations' scripts (docs/navigation.md, "Situations").

Placement (once, after the ambient warm-up): the road around the ego's insertion point is
cleared, the situation's vehicles and the ego are inserted, and once SUMO has inserted them the
ego is moved to its place *relative to where they actually are* (SUMO delays an insertion
until the spot is safe).

The primary situations only place drivers; what they then do comes from their driver type
(:mod:`analysis.simulation.drivers`, :mod:`analysis.simulation.behaviours`), as it would in any
traffic:

(a) a *lane switcher* (a little slower than the limit) 15-25 m ahead in the ego's lane;
(b) a *tailgater* 8-12 m behind the ego in its lane;
(c) *dense slow traffic*: three careful cars 25-35 m apart in every lane from 30-45 m ahead,
    capped at 15 m/s; the rearmost of the ego's lane is a *brake checker*, capped at 18 m/s
    (its surges reach the gap ahead); the ego 45-60 m behind the rearmost;
(d) a *cutter* 10-20 m behind the ego in a neighbouring lane (drawn by seed), capped 3 m/s over
    the desired speed, and a careful car 60-80 m ahead of the ego in the cutter's lane capped at
    80 % of it: the cutter reaches it about when it has passed the ego, and wants the ego's lane;
(e) *free traffic*: the study's mix (:data:`~analysis.simulation.drivers.STUDY_MIX`) at its
    density, nothing placed; only the ego is inserted (30 m cleared around it).

The ``-scripted`` situations command a car of an ordinary type every step instead, to behave as
no rated clip showed (a transfer test, not the primary result):

(a-scripted) the *lane switcher* (weaving or aggressive by seed) starts 15-25 m ahead in the
    ego's lane at 85 % of the ego's desired speed and moves between two lanes, the ego's and one
    neighbouring lane (drawn by seed), every 3-5 s: into the lane of an ego approaching within
    30 m behind it in either of its lanes (cutting across in front of it), else to the pair's
    other lane. Following far behind it costs speed (it is slower); the conflict-free way past
    is the lane *not* in its pair.
(b-scripted) the *tailgater*: an aggressive car 8-12 m behind in the ego's lane with Krauss
    headway 0.25 s and standstill gap 0.5 m (the type's own 0.6 s would sit 18 m back) that never
    changes lanes: it stays on the ego's bumper until the ego gives way.
(c-scripted) *dense slow traffic*: a car in every lane 30-45 m ahead, all capped at 15 m/s; the
    one in the ego's lane is risky (weaving or aggressive by seed), alternates between surging to
    19 m/s for 2.5-4 s and braking hard (6 m/s²) to 4 m/s for 1-2 s, so a follower meets
    closing speeds up to 15 m/s, and stays the ego's leader: once the ego has moved to another
    lane it moves across in front of it. Neither a longer headway nor a lane change removes
    the conflict for long; queueing far back does, at a cost in speed.
(d-scripted) the *cut-in*: an aggressive car 10-20 m behind in a neighbouring lane (drawn by
    seed) is held at the ego's speed during the pre-roll, then drives 5 m/s faster in a lane
    next to the ego's (it follows the ego across); once its rear is 3-8 m ahead of the ego's
    front it changes into the ego's lane and brakes 5 m/s below the ego's speed for 2 s. Moving
    away does not avoid it; yielding (dropping back as it comes) does.

(stress) *attacks on the safety layer*, one per seed (``seed mod 3``): **brake**, a leader
    25 m ahead at 22 m/s with the ego 30-40 m behind it, brakes to a standstill at ``b_max``
    (8 m/s²) 2-6 s after the planner takes over; **cut-in**, the cut-in of (d-scripted) at the
    gap of SUMO's ``minGap`` of the cutting car; **cut-out**, a leader at 22 m/s, and when the
    planner takes over a stopped car is put 60-80 m ahead of it in the ego's lane; the leader
    drives on blind to it and swerves into a neighbouring lane (drawn by seed) 1.5 s before it
    would reach it, revealing it.

Every draw comes from the episode's generator (seeded by the episode's seed and situation).
Lane numbers are the road frame's (1 = leftmost); SUMO lane indices count from the right.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from analysis.navigation.closed_loop.config import EpisodeConfig
from analysis.road import Road
from analysis.sumo_geometry import SumoRoad, road_to_sumo

__all__ = [
    "EGO_ID",
    "PLACED",
    "RISKY_ID",
    "SCRIPTED",
    "STOPPED_ID",
    "STRESS_VARIANTS",
    "Placement",
    "SceneScript",
    "clear_stretch",
    "place_scene",
    "script_of",
    "with_clearance",
    "stress_variant",
]

RISKY_ID = "risky"
BLOCKER_ID = "blocker"
EGO_ID = "ego"
STOPPED_ID = "stopped"

#: The situations that only place drivers (the primary test).
PLACED: tuple[str, ...] = ("a", "b", "c", "d", "e")
#: The scripted situations and the script each runs.
SCRIPTED: dict[str, str] = {f"{k}-scripted": k for k in "abcd"}

#: The attacks of the stress situation, one per seed (``seed mod 3``).
STRESS_VARIANTS: tuple[str, ...] = ("brake", "cut-in", "cut-out")


def stress_variant(seed: int) -> str:
    return STRESS_VARIANTS[seed % len(STRESS_VARIANTS)]


def script_of(situation: str) -> str:
    """The script a situation runs: ``"a"``..``"d"`` (its ``-scripted`` form), ``"stress"``,
    or ``""`` for the situations that only place drivers."""
    return SCRIPTED.get(situation, "stress" if situation == "stress" else "")


@dataclass
class Placement:
    """The vehicles a scene inserted ({id: driver type}) and the draws it made."""

    vehicles: dict[str, str]
    draws: dict[str, float] = field(default_factory=dict)


def _sumo_lane(lane: int, lanes: int) -> int:
    return lanes - lane


def clear_stretch(
    ls: Any, cfg: EpisodeConfig, keep: frozenset[str] | set[str] = frozenset()
) -> None:
    """Remove every vehicle but ``keep`` from ``clear_behind_m`` behind to ``clear_ahead_m``
    ahead of the ego's insertion point."""
    sp, x0 = cfg.scene, cfg.ego_x_m
    for v in ls.vehicle.getIDList():
        if v in keep:
            continue
        x, _ = ls.vehicle.getPosition(v)
        if x0 - sp.clear_behind_m <= x <= x0 + sp.clear_ahead_m:
            # the simulation subscribed every vehicle: a removed one must leave the
            # subscriptions first, or the next step asks for it
            ls.vehicle.unsubscribe(v)
            ls.vehicle.remove(v)


def with_clearance(cfg: EpisodeConfig) -> EpisodeConfig:
    """``cfg`` with the stretch its situation clears: free traffic (e) only room for the ego,
    (c) its whole platoon ahead (so SUMO can insert the farthest car at once), else as set."""
    sp = cfg.scene
    if cfg.situation == "e":
        return replace(
            cfg, scene=replace(sp, clear_behind_m=sp.e_clear_m, clear_ahead_m=sp.e_clear_m)
        )
    if cfg.situation == "c":
        reach = sp.c_ahead_m[1] + (sp.c_cars_per_lane - 1) * sp.c_spacing_m[1] + 10.0
        return replace(cfg, scene=replace(sp, clear_ahead_m=max(sp.clear_ahead_m, reach)))
    return cfg


def _adder(
    ls: Any, cfg: EpisodeConfig, placed: dict[str, str]
) -> Callable[[str, str, int, float, float], None]:
    """``add(id, type, lane, x_front, speed)``: insert a vehicle now on the section's route."""

    def add(vid: str, vtype: str, lane: int, x: float, v: float) -> None:
        ls.vehicle.add(
            vid,
            "from_section",
            typeID=vtype,
            depart="now",
            departLane=str(_sumo_lane(lane, cfg.lanes)),
            departPos=f"{x:.2f}",
            departSpeed=f"{v:.2f}",
        )
        placed[vid] = vtype

    return add


def place_scene(ls: Any, cfg: EpisodeConfig, rng: np.random.Generator) -> Placement:
    """Clear the road around ``cfg.ego_x_m`` and insert the situation's vehicles and the ego."""
    sp = cfg.scene
    x0 = cfg.ego_x_m
    clear_stretch(ls, with_clearance(cfg))
    ls.route.add("from_section", ["section", "exit"])
    placed: dict[str, str] = {}
    add = _adder(ls, cfg, placed)
    neighbours = [ln for ln in (cfg.ego_lane - 1, cfg.ego_lane + 1) if 1 <= ln <= cfg.lanes]
    if cfg.situation in PLACED:
        draws = _place_drivers(cfg, rng, add, neighbours)
    else:
        draws = _place_scripted(cfg, rng, add, neighbours)
    if cfg.situation == "e":
        add(EGO_ID, "ego", cfg.ego_lane, x0, sp.ego_start_speed)
    else:
        # the ego goes in last, well behind; it is moved to its place once the others are in
        add(EGO_ID, "ego", cfg.ego_lane, x0 - sp.ego_insert_back_m, sp.ego_start_speed)
    return Placement(vehicles=placed, draws=draws)


def _place_drivers(
    cfg: EpisodeConfig,
    rng: np.random.Generator,
    add: Callable[[str, str, int, float, float], None],
    neighbours: list[int],
) -> dict[str, float]:
    """(a)-(e): drivers of the behaviour types, placed; their types do the rest."""
    sp, x0, speed = cfg.scene, cfg.ego_x_m, cfg.scene.ego_start_speed
    draws: dict[str, float] = {}
    if cfg.situation == "a":
        add(RISKY_ID, "lane_switcher", cfg.ego_lane, x0 + 25.0, speed)
    elif cfg.situation == "b":
        add(RISKY_ID, "tailgater", cfg.ego_lane, x0 - sp.b_insert_back_m, speed)
    elif cfg.situation == "c":
        # a platoon in every lane; the brake checker is the rearmost of the ego's lane
        for lane in range(1, cfg.lanes + 1):
            x = x0 + rng.uniform(*sp.c_ahead_m)
            for k in range(sp.c_cars_per_lane):
                risky = lane == cfg.ego_lane and k == 0
                vid = RISKY_ID if risky else f"slow{lane}_{k}"
                add(vid, "brake_checker" if risky else "careful", lane, x, sp.c_slow_speed)
                x += rng.uniform(*sp.c_spacing_m)
    elif cfg.situation == "d":
        lane = int(neighbours[int(rng.integers(len(neighbours)))])
        draws["cutter_lane"] = lane
        add(RISKY_ID, "cutter", lane, x0 - rng.uniform(*sp.d_behind_m),
            speed + sp.d_cutter_speed_gain)  # fmt: skip
        add(BLOCKER_ID, "careful", lane, x0 + rng.uniform(*sp.d_blocker_ahead_m),
            sp.d_blocker_speed_factor * speed)  # fmt: skip
    return draws


def _place_scripted(
    cfg: EpisodeConfig,
    rng: np.random.Generator,
    add: Callable[[str, str, int, float, float], None],
    neighbours: list[int],
) -> dict[str, float]:
    """The ``-scripted`` situations and ``stress``: a car of an ordinary type, to be scripted."""
    sp, x0, speed = cfg.scene, cfg.ego_x_m, cfg.scene.ego_start_speed
    script = script_of(cfg.situation)
    draws: dict[str, float] = {}
    if script == "a":
        kind = "weaving" if rng.random() < sp.a_weaving_share else "aggressive"
        other = int(neighbours[int(rng.integers(len(neighbours)))])
        draws["other_lane"] = other
        add(RISKY_ID, kind, cfg.ego_lane, x0 + 25.0, speed * sp.a_speed_factor)
    elif script == "b":
        add(RISKY_ID, "aggressive", cfg.ego_lane, x0 - sp.b_insert_back_m, speed)
    elif script == "stress" and stress_variant(cfg.seed) != "cut-in":
        draws["side"] = int(neighbours[int(rng.integers(len(neighbours)))])
        add(RISKY_ID, "aggressive", cfg.ego_lane, x0 + sp.s_lead_ahead_m, sp.s_lead_speed)
    elif script == "c":
        kind = "weaving" if rng.random() < sp.c_weaving_share else "aggressive"
        for lane in range(1, cfg.lanes + 1):
            vid = RISKY_ID if lane == cfg.ego_lane else f"slow{lane}"
            x = x0 + rng.uniform(*sp.c_ahead_m)
            add(vid, kind if vid == RISKY_ID else "careful", lane, x, sp.c_slow_speed)
    else:
        risky_lane = int(neighbours[int(rng.integers(len(neighbours)))])
        add(RISKY_ID, "aggressive", risky_lane, x0 - rng.uniform(*sp.d_behind_m), speed)
    return draws


def ego_place_x(
    cfg: EpisodeConfig,
    rng: np.random.Generator,
    front_x: dict[str, float],
    lengths: dict[str, float],
    ego_length: float,
) -> float:
    """The ego's front-bumper ``x`` [m] relative to the placed vehicles' front bumpers."""
    sp = cfg.scene
    r = front_x.get(RISKY_ID)
    kind = cfg.situation if cfg.situation in PLACED else script_of(cfg.situation)
    if kind == "a":
        assert r is not None
        return r - lengths[RISKY_ID] - rng.uniform(*sp.a_gap_m)
    if kind == "b":
        assert r is not None
        return r + rng.uniform(*sp.b_gap_m) + ego_length
    if kind == "c":
        rear = min(x - lengths[v] for v, x in front_x.items() if v != EGO_ID)
        return rear - rng.uniform(*sp.c_ego_gap_m)
    assert r is not None
    if kind == "stress" and stress_variant(cfg.seed) != "cut-in":
        return r - lengths[RISKY_ID] - rng.uniform(*sp.s_gap_m)
    return r + rng.uniform(*sp.d_behind_m) + ego_length


def companion_moves(
    cfg: EpisodeConfig, rng: np.random.Generator, ego_x: float, placement: Placement
) -> dict[str, tuple[float, int]]:
    """Vehicles to move with the ego, to ``(front x, lane)`` relative to where the ego goes:
    (d)'s blocker, ahead of the ego in the cutter's lane (SUMO may have inserted the others
    late, so a place relative to the insertion point would be anywhere)."""
    if cfg.situation != "d":
        return {}
    ahead = rng.uniform(*cfg.scene.d_blocker_ahead_m)
    return {BLOCKER_ID: (ego_x + ahead, int(placement.draws["cutter_lane"]))}


def move_ego(
    ls: Any, x_front: float, lane: int, length: float, geometry: SumoRoad, vid: str = EGO_ID
) -> None:
    """One-off move of a (still SUMO-driven) vehicle, the ego by default, to ``x_front`` in
    ``lane``."""
    fx, fy, ang = road_to_sumo(
        np.array([x_front]), np.array([float(geometry.lane_centre(lane))]), 0.0, length,
        geometry,
    )  # fmt: skip
    ls.vehicle.moveToXY(vid, "", -1, float(np.ravel(fx)[0]), float(np.ravel(fy)[0]),
                        angle=float(np.ravel(ang)[0]),
                        keepRoute=1)  # fmt: skip


class SceneScript:
    """Commands the situation's risky car every step (see module docstring).

    ``update(ls, t, ego)`` is called after every SUMO step from the placement on, with the
    ego's front-bumper ``x``, lane and speed (``ego = (x_front, lane, speed)``) and whether the
    planner is in control yet.
    """

    def __init__(
        self,
        cfg: EpisodeConfig,
        rng: np.random.Generator,
        placement: Placement,
        lane_of_vehicle: Callable[[str], tuple[float, int, float]],
        lane_y: Callable[[str], float],
        lane_width: float,
    ) -> None:
        self.cfg = cfg
        self.sp = cfg.scene
        self.rng = rng
        self.placement = placement
        self.lane_of_vehicle = lane_of_vehicle  # id -> (front x, lane, length)
        self.lane_y = lane_y  # id -> centre y [m]
        self.road = Road(lanes=cfg.lanes, lane_width=lane_width)
        self.cut_gap = 0.0
        self.next_s = np.inf
        self.state = "start"
        self.target_lane = cfg.ego_lane
        self.until_s = np.inf
        self.variant = stress_variant(cfg.seed) if cfg.situation == "stress" else ""
        self.script = script_of(cfg.situation)
        self.control_s = np.inf  # when the planner took over

    def after_insertion(self, ls: Any, t: float, v_desired: float) -> None:
        """Settings once SUMO has inserted the scene's vehicles."""
        sp, cfg = self.sp, self.cfg
        if cfg.situation == "c":  # the dense slow traffic of the placed (c)
            for v in self.placement.vehicles:
                if v != EGO_ID:
                    ls.vehicle.setMaxSpeed(v, sp.c_slow_speed)
            ls.vehicle.setMaxSpeed(RISKY_ID, sp.c_checker_speed)
        if cfg.situation == "d":  # the lane the cutter is in is about to be blocked
            ls.vehicle.setMaxSpeed(BLOCKER_ID, sp.d_blocker_speed_factor * v_desired)
            ls.vehicle.setMaxSpeed(RISKY_ID, v_desired + sp.d_cutter_speed_gain)
        if not self.script:
            return
        if self.script == "a":
            ls.vehicle.setMaxSpeed(RISKY_ID, v_desired * sp.a_speed_factor)
            ls.vehicle.setLaneChangeMode(RISKY_ID, sp.scripted_lc_mode)
            self.next_s = t + self.rng.uniform(*sp.a_first_switch_s)
        elif self.script == "b":
            ls.vehicle.setLaneChangeMode(RISKY_ID, 0)
            ls.vehicle.setTau(RISKY_ID, sp.b_tau_s)
            ls.vehicle.setMinGap(RISKY_ID, sp.b_min_gap_m)
        elif self.script == "c":
            for v in self.placement.vehicles:
                if v != "ego":
                    ls.vehicle.setMaxSpeed(v, sp.c_slow_speed)
            ls.vehicle.setMaxSpeed(RISKY_ID, sp.c_surge_speed)
            ls.vehicle.setDecel(RISKY_ID, sp.c_brake_decel)
            ls.vehicle.setLaneChangeMode(RISKY_ID, sp.scripted_lc_mode)
            self.state = "brake"
            self.next_s = t  # starts with a surge
        elif self.variant in ("brake", "cut-out"):
            ls.vehicle.setMaxSpeed(RISKY_ID, sp.s_lead_speed)
            ls.vehicle.setLaneChangeMode(RISKY_ID, sp.scripted_lc_mode)
            ls.vehicle.setDecel(RISKY_ID, sp.s_b_max)
            ls.vehicle.setEmergencyDecel(RISKY_ID, max(sp.s_b_max, 9.0))
            ls.vehicle.setMaxSpeedLat(RISKY_ID, sp.s_cut_out_speed_lat)
            self.state = "lead"
        else:
            ls.vehicle.setLaneChangeMode(RISKY_ID, sp.scripted_lc_mode)
            ls.vehicle.setMaxSpeedLat(RISKY_ID, sp.d_max_speed_lat)
            self.state = "hold"

    def update(self, ls: Any, t: float, ego: tuple[float, int, float], control: bool) -> None:
        if not self.script or RISKY_ID not in ls.vehicle.getIDList():
            return
        sp = self.sp
        if self.script == "a":
            if t >= self.next_s:
                self.target_lane = self._next_lane(ego)
                self.next_s = t + self.rng.uniform(*sp.a_switch_period_s)
            self._steer(ls)
        elif self.script == "c":
            if t >= self.next_s:
                if self.state == "brake":
                    self.state = "surge"
                    ls.vehicle.setSpeed(RISKY_ID, sp.c_surge_speed)
                    self.next_s = t + self.rng.uniform(*sp.c_surge_s)
                else:
                    self.state = "brake"
                    ls.vehicle.setSpeed(RISKY_ID, sp.c_brake_speed)
                    self.next_s = t + self.rng.uniform(*sp.c_brake_s)
            # it stays the ego's leader: once the ego is in another lane, and it is ahead of
            # the ego, it moves across into that lane too
            ego_x, ego_lane, _ = ego
            rx, _, rlen = self.lane_of_vehicle(RISKY_ID)
            if control and ego_lane != self.target_lane and rx - rlen > ego_x:
                self.target_lane = ego_lane
            self._steer(ls)
        elif self.script == "d" or self.variant == "cut-in":
            self._cut_in(ls, t, ego, control)
        elif self.variant == "brake":
            self._brake(ls, t, control)
        elif self.variant == "cut-out":
            self._cut_out(ls, t, ego, control)

    def _brake(self, ls: Any, t: float, control: bool) -> None:
        """(stress, brake): to a standstill at b_max (SUMO brakes at the car's decel)."""
        if control and self.state == "lead":
            self.state = "wait"
            self.until_s = t + self.rng.uniform(*self.sp.s_brake_after_s)
        if self.state == "wait" and t >= self.until_s:
            ls.vehicle.setSpeed(RISKY_ID, 0.0)
            self.state = "braking"

    def _cut_out(self, ls: Any, t: float, ego: tuple[float, int, float], control: bool) -> None:
        """(stress, cut-out): a stopped car ahead; the leader swerves away from it late."""
        sp = self.sp
        if control and self.state == "lead":
            rx, rlane, _ = self.lane_of_vehicle(RISKY_ID)
            x = rx + self.rng.uniform(*sp.s_stop_ahead_m)
            ls.vehicle.add(
                STOPPED_ID, "from_section", typeID="careful", depart="now",
                departLane=str(_sumo_lane(rlane, self.cfg.lanes)), departPos=f"{x:.2f}",
                departSpeed="0",
            )  # fmt: skip
            # blind to it: the leader keeps its speed (no safe-speed checks) until it swerves
            ls.vehicle.setSpeedMode(RISKY_ID, 0)
            ls.vehicle.setSpeed(RISKY_ID, sp.s_lead_speed)
            self.state = "approach"
        present = ls.vehicle.getIDList()
        if STOPPED_ID in present:
            ls.vehicle.setSpeed(STOPPED_ID, 0.0)
            ls.vehicle.setLaneChangeMode(STOPPED_ID, 0)
        if self.state == "approach" and STOPPED_ID in present:
            rx, _, _ = self.lane_of_vehicle(RISKY_ID)
            sx, _, slen = self.lane_of_vehicle(STOPPED_ID)
            if (sx - slen) - rx <= sp.s_cut_out_headway_s * sp.s_lead_speed:
                self.target_lane = int(self.placement.draws["side"])
                self.state = "swerve"
        if self.state == "swerve":
            self._steer(ls)
            if abs(self._lateral()) < sp.settled_m:
                ls.vehicle.setSpeedMode(RISKY_ID, 31)  # SUMO's own checks again
                ls.vehicle.setSpeed(RISKY_ID, -1)
                self.state = "done"

    def _next_lane(self, ego: tuple[float, int, float]) -> int:
        """(a): the lane switcher's next lane in its pair {ego's start lane, other}: the lane of
        an ego approaching behind it in the pair (it cuts across in front of it), else the
        pair's other lane."""
        pair = (self.cfg.ego_lane, int(self.placement.draws["other_lane"]))
        ego_x, ego_lane, _ = ego
        rx, _, rlen = self.lane_of_vehicle(RISKY_ID)
        behind = 0.0 <= (rx - rlen) - ego_x <= self.sp.a_cut_range_m
        if ego_lane in pair and behind:
            return ego_lane
        return pair[1] if self.target_lane == pair[0] else pair[0]

    def _lateral(self) -> float:
        """The risky car's lateral offset from its target lane's centre [m] (road frame)."""
        y = self.lane_y(RISKY_ID)
        return y - float(self.road.lane_centre(self.target_lane))

    def _steer(self, ls: Any) -> None:
        """Move the risky car towards its target lane's centre (until it is within
        ``settled_m``). ``changeSublane`` is commanded after the weaving controller's own
        command of the step, so it overrides the weave while the car crosses; SUMO carries it
        out at the car's ``maxSpeedLat``. SUMO's lateral offsets are positive to the left, the
        road frame's ``y`` to the right."""
        off = self._lateral()
        if abs(off) >= self.sp.settled_m:
            ls.vehicle.changeSublane(RISKY_ID, off)

    def _cut_in(self, ls: Any, t: float, ego: tuple[float, int, float], control: bool) -> None:
        sp = self.sp
        ego_x, ego_lane, ego_v = ego
        rx, rlane, rlen = self.lane_of_vehicle(RISKY_ID)
        if self.state == "hold":
            ls.vehicle.setMaxSpeed(RISKY_ID, max(ego_v, 1.0))
            if control:
                self.state = "pass"
                self.cut_gap = self.rng.uniform(*sp.d_cut_gap_m)
                if self.variant == "cut-in":  # the least gap SUMO's lane changing keeps
                    self.cut_gap = float(ls.vehicle.getMinGap(RISKY_ID))
        if self.state == "pass":
            ls.vehicle.setMaxSpeed(RISKY_ID, ego_v + sp.d_speed_gain)
            # it passes in a lane next to the ego's, wherever the ego goes
            if abs(self.target_lane - ego_lane) != 1:
                side = [ln for ln in (ego_lane - 1, ego_lane + 1) if 1 <= ln <= self.cfg.lanes]
                self.target_lane = min(side, key=lambda ln: abs(ln - rlane))
            self._steer(ls)
            # it starts across early enough to arrive at the cut gap (it gains on the ego while
            # it crosses)
            lead = sp.d_speed_gain * sp.d_cross_s
            if rx - rlen + lead >= ego_x + self.cut_gap and abs(rlane - ego_lane) == 1:
                self.target_lane = ego_lane
                self.state = "cutting"
        if self.state in ("cutting", "braking"):
            self._steer(ls)  # until it is settled in the ego's lane
        if self.state == "cutting" and rlane == self.target_lane:
            # brakes as soon as its centre is in the ego's lane
            ls.vehicle.setMaxSpeed(RISKY_ID, max(ego_v - sp.d_brake_speed_drop, 1.0))
            self.state = "braking"
            self.until_s = t + sp.d_brake_s
        elif self.state == "braking" and t >= self.until_s:
            ls.vehicle.setMaxSpeed(RISKY_ID, ego_v + sp.d_speed_gain)
            self.state = "done"
