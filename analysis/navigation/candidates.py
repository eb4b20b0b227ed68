"""Candidate trajectories sampled in AutonoVi's spirit (Best et al. 2017; paper §V).

AutonoVi samples steering and velocity into candidates. Here each candidate is a manoeuvre —
keep the lane, change one lane left, change one lane right — crossed with a constant
longitudinal acceleration. A manoeuvre is a minimum-jerk (quintic) lateral path from the ego's
current lateral position and lateral velocity to the target lane centre; the steering sequence
that makes the kinematic bicycle follow it is solved exactly (:func:`steering_for_path`) and the
bicycle is then rolled forward, so every candidate is a steering × acceleration sequence that the
vehicle model can drive.

A lane change's path is a function of time (it takes 3 or 4.5 s). Keeping the lane re-centres
along a path that is a function of the *distance travelled* instead, over the distance the
ego covers in ``keep_duration`` at its current speed (at least ``keep_min_distance``): its
curvature, hence its steering, does not depend on how fast the ego goes, so a keep candidate
that brakes to a stop before it is re-centred simply stops part-way along the path. The
hardest-braking keep candidate is therefore feasible at every speed down to standstill: it is
the emergency stop of the safety layer (:mod:`analysis.navigation.safety`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.navigation.bicycle import (
    BicycleParams,
    Rollout,
    rollout,
    saturated_speed,
    steering_for_path,
)
from analysis.road import DEFAULT_VEHICLE_WIDTH, Road

__all__ = [
    "CandidateParams",
    "Candidates",
    "sample_candidates",
    "candidates_from_controls",
]


@dataclass(frozen=True)
class CandidateParams:
    """How the default candidate set is sampled.

    Attributes
    ----------
    accelerations : tuple of float
        Constant longitudinal accelerations [m/s²] crossed with every manoeuvre; −6 and −8 are
        emergency braking, there so that closing fast on a slow car leaves a collision-free
        candidate (smoothness makes them expensive otherwise).
    lane_change_durations : tuple of float
        Durations [s] of the lateral move of a lane change (3 s and 4.5 s: a brisk and a
        relaxed change; 3.7 m in 3 s peaks at 2.4 m/s² lateral).
    keep_duration : float
        Keeping the lane returns to its centre over the distance covered in this time [s] at
        the current speed.
    keep_min_distance : float
        ... but over no less than this distance [m]: half a lane (1.85 m) of offset over 10 m
        curves at most 10/√3·1.85/10² = 0.11 1/m, a steering angle of 0.30 rad (limit 0.5).
    keep_max_heading : float
        ... and over no less than the distance that keeps the path's heading under this [rad]
        (a quintic over ``L`` climbs at most ``1.875 Δy / L``): a nearly stopped ego making
        room for a car reaching into its lane otherwise yawed up to 0.2 rad over 10 m, and its
        front corner reached into the next lane (the one ego-at-fault collision of the
        held-out run of the safety layer).
    """

    accelerations: tuple[float, ...] = (-8.0, -6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0)
    lane_change_durations: tuple[float, ...] = (3.0, 4.5)
    keep_duration: float = 2.0
    keep_min_distance: float = 10.0
    keep_max_heading: float = 0.08


@dataclass(frozen=True)
class Candidates:
    """``K`` candidate trajectories over one horizon.

    Attributes
    ----------
    ids : list of str
        Stable names such as ``"keep/a=+0.0"`` or ``"left/T=3.0/a=-2.0"``.
    lane_offset : ndarray of int, shape (K,)
        Target lane minus current lane (-1 left, 0 keep, +1 right); from the end position for
        client-given candidates.
    end_lane : ndarray of int, shape (K,)
        Lane at the end of the horizon (1 = leftmost).
    states : Rollout
        The bicycle states.
    feasible : ndarray of bool, shape (K,)
        False when the candidate exceeds the steering or lateral-acceleration limit or leaves the
        road.
    """

    ids: list[str]
    lane_offset: np.ndarray
    end_lane: np.ndarray
    states: Rollout
    feasible: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


def _quintic(delta: np.ndarray, vy0: float, duration: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Minimum-jerk lateral offset [m] at times ``t`` [s] from (0, vy0, 0) to (delta, 0, 0).

    ``delta`` and ``duration`` have shape (K, 1), ``t`` shape (n,); constant after ``duration``.
    """
    T = duration
    c3 = (20.0 * delta - 12.0 * vy0 * T) / (2.0 * T**3)
    c4 = (-30.0 * delta + 16.0 * vy0 * T) / (2.0 * T**4)
    c5 = (12.0 * delta - 6.0 * vy0 * T) / (2.0 * T**5)
    tau = np.minimum(t, T)
    return vy0 * tau + c3 * tau**3 + c4 * tau**4 + c5 * tau**5


def _feasibility(
    states: Rollout, *, road: Road, ego_width: float, params: BicycleParams
) -> np.ndarray:
    """Steering, lateral-acceleration and road-edge limits, per candidate."""
    raw_ok = np.ones(states.x.shape[0], dtype=bool)
    lat_acc = states.v[:, :-1] ** 2 * np.tan(states.steer) / params.wheelbase
    raw_ok &= np.abs(lat_acc).max(axis=1) <= params.max_lateral_accel
    raw_ok &= np.abs(states.steer).max(axis=1) < params.max_steer
    half = 0.5 * ego_width
    raw_ok &= (states.y.min(axis=1) >= half - 0.3) & (
        states.y.max(axis=1) <= road.width - half + 0.3
    )
    return raw_ok


def _manoeuvres(
    lane: int, lanes: int, params: CandidateParams
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """The default set's names, lane offsets, lateral durations [s] and accelerations [m/s²]:
    per acceleration, keep, then left and right (those that stay on the road) × durations."""
    offsets: list[int] = []
    durations: list[float] = []
    accels: list[float] = []
    ids: list[str] = []
    for a in params.accelerations:  # a few dozen names; building them is not the hot path
        offsets.append(0)
        durations.append(params.keep_duration)
        accels.append(a)
        ids.append(f"keep/a={a:+.1f}")
        for off, name in ((-1, "left"), (1, "right")):
            if not 1 <= lane + off <= lanes:
                continue
            for dur in params.lane_change_durations:
                offsets.append(off)
                durations.append(dur)
                accels.append(a)
                ids.append(f"{name}/T={dur:.1f}/a={a:+.1f}")
    return (
        ids,
        np.asarray(offsets, dtype=np.int64),
        np.asarray(durations),
        np.asarray(accels, dtype=np.float64),
    )


def _lateral_paths(
    y: float,
    heading: float,
    speed: float,
    offset: np.ndarray,
    target: np.ndarray,
    durations: np.ndarray,
    v: np.ndarray,
    *,
    dt: float,
    n_steps: int,
    params: CandidateParams,
) -> np.ndarray:
    """The lateral path [m] of every candidate at the steps 0..T+1: a lane change's quintic in
    time; keeping the lane's quintic over the distance travelled (module docstring)."""
    t_path = np.arange(n_steps + 2) * dt
    vy0 = float(max(speed, 0.0) * np.sin(heading))
    y_path = y + _quintic(target - y, vy0, durations[:, None], t_path)
    keep = offset == 0
    dist = np.zeros((int(keep.sum()), n_steps + 2))
    np.cumsum(v[keep] * dt, axis=1, out=dist[:, 1:])
    delta = target[keep] - y  # (K_keep, 1)
    length = np.maximum(
        max(max(speed, 0.0) * params.keep_duration, params.keep_min_distance),
        1.875 * np.abs(delta) / np.tan(params.keep_max_heading),
    )
    y_path[keep] = y + _quintic(delta, float(np.tan(heading)), length, dist)
    return y_path


def sample_candidates(
    *,
    x: float,
    y: float,
    heading: float,
    speed: float,
    lane: int,
    road: Road,
    horizon_s: float = 3.0,
    dt: float = 0.1,
    ego_width: float = DEFAULT_VEHICLE_WIDTH,
    params: CandidateParams = CandidateParams(),
    bicycle: BicycleParams = BicycleParams(),
    keep_y: float | None = None,
) -> Candidates:
    """The default candidate set: {keep, left, right} × durations × accelerations.

    Parameters
    ----------
    x, y : float
        Ego centre [m] in the road frame.
    heading : float
        Ego heading [rad].
    speed : float
        Ego speed [m/s].
    lane : int
        Ego lane (1 = leftmost); lane changes that would leave ``1..road.lanes`` are not
        sampled.
    road : Road
    horizon_s, dt : float
        Horizon and step [s].
    keep_y : float, optional
        Where keeping the lane goes [m] (default: the lane centre; the planner moves it off
        the centre to leave room to a car alongside that reaches into the lane).

    Returns
    -------
    Candidates
    """
    n_steps = int(round(horizon_s / dt))
    ids, offset, durations, accels = _manoeuvres(lane, road.lanes, params)
    acc = np.repeat(accels[:, None], n_steps, axis=1)
    v = saturated_speed(max(speed, 0.0), acc, dt, bicycle.max_speed)
    target = road.lane_centre(lane + offset)[:, None]
    if keep_y is not None:
        target = np.where(offset[:, None] == 0, keep_y, target)
    y_path = _lateral_paths(
        y, heading, speed, offset, target, durations, v, dt=dt, n_steps=n_steps, params=params
    )
    steer = steering_for_path(y_path, v, heading, dt=dt, params=bicycle)
    states = rollout(x, y, heading, speed, steer, acc, dt=dt, params=bicycle)
    feasible = _feasibility(states, road=road, ego_width=ego_width, params=bicycle)
    # Raw (unclipped) steering beyond the limit marks the path itself as undrivable.
    feasible &= np.abs(steer).max(axis=1) < bicycle.max_steer
    end_lane = road.lane_of(states.y[:, -1])
    return Candidates(
        ids=ids, lane_offset=offset, end_lane=end_lane, states=states, feasible=feasible
    )


def candidates_from_controls(
    ids: list[str],
    steer: np.ndarray,
    accel: np.ndarray,
    *,
    x: float,
    y: float,
    heading: float,
    speed: float,
    lane: int,
    road: Road,
    dt: float = 0.1,
    ego_width: float = DEFAULT_VEHICLE_WIDTH,
    bicycle: BicycleParams = BicycleParams(),
) -> Candidates:
    """Candidates given by a client as steering [rad] and acceleration [m/s²] sequences.

    ``steer`` and ``accel`` have shape (K, T); the bicycle is rolled from the ego state.
    """
    states = rollout(x, y, heading, speed, steer, accel, dt=dt, params=bicycle)
    feasible = _feasibility(states, road=road, ego_width=ego_width, params=bicycle)
    feasible &= np.abs(np.asarray(steer)).max(axis=1) < bicycle.max_steer
    end_lane = road.lane_of(states.y[:, -1])
    return Candidates(
        ids=list(ids),
        lane_offset=end_lane - lane,
        end_lane=end_lane,
        states=states,
        feasible=feasible,
    )
