"""Behaviours SUMO's parameters cannot give a driver type, commanded through the SUMO API.

SUMO's vehicle-type parameters give headway (``tau``), gap acceptance (``lcAssertive``,
``minGapLat``), cooperation and eagerness; they do not give a driver who surges and brakes for
no reason, who brakes hard when someone follows closely, or who changes lanes back and forth.
Those are written here, once, as parameters of a driver type (:class:`Surge`,
:class:`BrakeCheck`, :class:`LaneSwitch`), and :class:`BehaviourController` commands them for
*every* vehicle of such a type wherever the type drives: the sample traffic, the study's clips
and the closed loop alike. A behaviour reacts to whoever is there (its follower, its lanes),
never to one chosen vehicle.

Each vehicle's draws come from ``numpy.random.default_rng([seed, number, 1])`` (``number``: its
insertion number), so a run is reproducible and one vehicle's draws do not depend on another's.
Units: seconds, metres, m/s, m/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BehaviourController", "BrakeCheck", "LaneSwitch", "StepController", "Surge"]


@dataclass(frozen=True)
class Surge:
    """Speed surging: the desired speed alternates between ``high_factor`` and ``low_factor``
    times the vehicle's own drawn desired speed, each held for a duration drawn uniformly from
    ``hold_s``. The desired speed moves to its new value at ``decel`` [m/s²] (ordinary braking)
    rather than at once, so a surge is never mistaken for a brake check: Krauss alone would drop
    to a lower desired speed at the type's full ``decel``. Car following stays SUMO's (Krauss
    keeps its safe speed)."""

    high_factor: float
    low_factor: float
    hold_s: tuple[float, float]
    decel: float = 1.5


@dataclass(frozen=True)
class BrakeCheck:
    """Brake-checking: while a follower's time headway to this car is below
    ``trigger_headway_s``, the driver brakes at ``decel`` [m/s²] by ``speed_drop_mps`` (not
    below ``min_speed_mps``) and holds that speed for ``hold_s``, at rate ``rate_per_min`` (a
    Poisson rate while triggered) and at most once every ``cooldown_s``."""

    trigger_headway_s: float
    decel: float
    speed_drop_mps: float
    hold_s: float
    rate_per_min: float
    cooldown_s: float
    min_speed_mps: float = 2.0


@dataclass(frozen=True)
class LaneSwitch:
    """Lane switching: every period drawn uniformly from ``period_s``, a request to move one
    lane over (left or right at random where both exist), which SUMO carries out when its
    safety rules allow (SUMO's lane-change mode is left at its default)."""

    period_s: tuple[float, float]
    #: how long SUMO keeps trying the requested lane [s]
    request_s: float = 3.0


@dataclass
class _State:
    rng: np.random.Generator
    speed_factor: float
    decel: float
    surging: bool = False
    next_surge_s: float = 0.0
    factor: float = 1.0  # the surge's current multiple of the own desired speed
    braking_until_s: float = -math.inf
    next_check_s: float = -math.inf
    next_switch_s: float = math.inf


class StepController:
    """Base of the controllers that command vehicles through the SUMO API after every step
    (this module's :class:`BehaviourController`, the weaving controller of
    :mod:`analysis.simulation.run`).

    Parameters
    ----------
    sumo : module
        ``libsumo`` or ``traci`` (connected).
    seed : int
        Seeds each vehicle's random draws, with its insertion number.
    step_s : float
        Simulation step [s].
    """

    def __init__(self, sumo: Any, *, seed: int, step_s: float) -> None:
        self.sumo = sumo
        self.seed = int(seed)
        self.step_s = float(step_s)


class BehaviourController(StepController):
    """Commands :class:`Surge`, :class:`BrakeCheck` and :class:`LaneSwitch` every step
    (parameters: :class:`StepController`)."""

    def __init__(self, sumo: Any, *, seed: int, step_s: float) -> None:
        super().__init__(sumo, seed=seed, step_s=step_s)
        self._types: dict[str, Any] = {}
        self._state: dict[str, _State] = {}
        #: braking events commanded so far: (time [s], vehicle, follower, its headway [s])
        self.brake_checks: list[tuple[float, str, str, float]] = []

    def add(self, sumo_id: str, number: int, driver_type: Any, time_s: float) -> None:
        """Start commanding ``sumo_id`` if its type has a behaviour (else do nothing)."""
        if not (driver_type.surge or driver_type.brake_check or driver_type.lane_switch):
            return
        rng = np.random.default_rng([self.seed, int(number), 1])
        st = _State(
            rng=rng,
            speed_factor=float(self.sumo.vehicle.getSpeedFactor(sumo_id)),
            decel=float(driver_type.decel),
        )
        if driver_type.surge is not None:
            st.surging = bool(rng.random() < 0.5)
            st.next_surge_s = time_s  # set at once
        if driver_type.lane_switch is not None:
            st.next_switch_s = time_s + float(rng.uniform(*driver_type.lane_switch.period_s))
        self._types[sumo_id] = driver_type
        self._state[sumo_id] = st

    def update(self, time_s: float, present: set[str]) -> None:
        """Command every controlled vehicle still in ``present`` for the next step."""
        for v in [v for v in self._state if v not in present]:
            del self._state[v], self._types[v]
        for v, st in self._state.items():
            t = self._types[v]
            if t.surge is not None:
                self._surge(v, st, t.surge, time_s)
            if t.brake_check is not None:
                self._brake_check(v, st, t.brake_check, time_s)
            if t.lane_switch is not None:
                self._lane_switch(v, st, t.lane_switch, time_s)

    def _surge(self, v: str, st: _State, surge: Surge, time_s: float) -> None:
        if time_s >= st.next_surge_s:
            st.surging = not st.surging
            st.next_surge_s = time_s + float(st.rng.uniform(*surge.hold_s))
        want = surge.high_factor if st.surging else surge.low_factor
        if want == st.factor:
            return
        ve = self.sumo.vehicle
        # the desired speed changes by at most ``decel`` per second of the lane's limit
        limit = max(float(ve.getAllowedSpeed(v)) * st.speed_factor, 1.0)
        step = surge.decel * self.step_s / limit
        st.factor = (
            want if abs(want - st.factor) <= step else st.factor + np.sign(want - st.factor) * step
        )
        ve.setSpeedFactor(v, st.speed_factor * st.factor)

    def _brake_check(self, v: str, st: _State, check: BrakeCheck, time_s: float) -> None:
        ve = self.sumo.vehicle
        if st.braking_until_s > -math.inf and time_s >= st.braking_until_s:
            ve.setSpeed(v, -1.0)  # back to SUMO's own car following
            ve.setDecel(v, st.decel)
            st.braking_until_s = -math.inf
        if st.braking_until_s > -math.inf or time_s < st.next_check_s:
            return
        follower, gap = ve.getFollower(v, 60.0)
        if not follower:
            return
        headway = gap / max(float(ve.getSpeed(follower)), 0.1)
        speed = float(ve.getSpeed(v))
        if headway >= check.trigger_headway_s or speed <= check.min_speed_mps + 0.5:
            return
        if st.rng.random() >= 1.0 - math.exp(-check.rate_per_min / 60.0 * self.step_s):
            return
        target = max(speed - check.speed_drop_mps, check.min_speed_mps)
        ve.setDecel(v, check.decel)
        ve.setSpeed(v, target)  # reached at ``decel``, then held
        st.braking_until_s = time_s + (speed - target) / check.decel + check.hold_s
        st.next_check_s = time_s + check.cooldown_s
        self.brake_checks.append((time_s, v, str(follower), float(headway)))

    def _lane_switch(self, v: str, st: _State, switch: LaneSwitch, time_s: float) -> None:
        if time_s < st.next_switch_s:
            return
        st.next_switch_s = time_s + float(st.rng.uniform(*switch.period_s))
        ve = self.sumo.vehicle
        edge = ve.getRoadID(v)
        if edge.startswith(":"):  # inside a junction: no lanes to choose from
            return
        lanes = int(self.sumo.edge.getLaneNumber(edge))
        index = int(ve.getLaneIndex(v))
        options = [d for d in (-1, 1) if 0 <= index + d < lanes]
        if options:
            ve.changeLaneRelative(v, int(st.rng.choice(options)), switch.request_s)
