"""The safety layer: the RSS distance check, the proper response and the harm-limiting fallback.

One module decides, for the endpoint and the closed loop alike, which candidate the ego drives
once the cost has ranked them (:func:`choose`). The rules follow Responsibility-Sensitive
Safety (Shalev-Shwartz, Shammah & Shashua 2017, "On a Formal Model of Safe and Scalable
Self-driving Cars", arXiv:1708.06374):

- **Safe longitudinal distance.** Behind a car in its path, the ego keeps at least
  ``d_min = [v_r·ρ + ½·a_acc·ρ² + (v_r + ρ·a_acc)²/(2·b_min) − v_f²/(2·b_max)]₊`` bumper to
  bumper (:func:`rss_min_gap`), ``v_r`` its own speed and ``v_f`` the other's: if the car ahead
  brakes at up to ``b_max`` and the ego, after accelerating at up to ``a_acc`` for its response
  time ``ρ``, brakes at ``b_min``, the two never touch.
- **Lateral rule (cut-ins).** A car counts as *in the ego's path* when the lateral gap between
  the bodies is less than ``μ`` plus how far it can still come toward the ego: its lateral speed
  toward the ego for ``ρ``, then ``a_lat`` more for ``ρ``, then braking laterally at ``b_lat``
  (:func:`lateral_reach`). A car starting a lane change toward the ego's lane is in its path
  from the start of the move; so is a car whose body reaches within half a lane of the ego's
  centre line (it straddles the ego's lane).
- **Proper response.** A candidate is *RSS-admissible* when at every step of the horizon the
  ego keeps ``d_min`` to every car in its path ahead (neighbours predicted with their observed
  acceleration), or brakes at ``b_min`` or harder over that step, or stands still; and, when
  its own lateral move brings it into the path of a car behind, leaves that car ``d_min``
  (the ego must not cut in). When ``d_min`` is already violated now, only candidates braking at
  ``b_min`` from the first step keep this: the ego brakes.
- **Harm-limiting fallback.** When no feasible candidate is collision-free and admissible, the
  ego takes the one with the smallest impact speed (0 = no contact of the bare rectangles),
  never a lane change into a car alongside, never an acceleration toward a car ahead closer
  than the RSS distance, and, when that distance is violated now, one braking at ``b_min``;
  ties go to keeping the lane, then the later contact, then the cost.

The emergency stop (``keep`` at the hardest braking, the candidate set's lowest acceleration)
is feasible at every speed (its lateral path is defined over distance, see
:mod:`analysis.navigation.candidates`), and it is always admissible; the layer therefore only
falls back when even stopping in the lane would touch a predicted car.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from analysis.errors import InputError
from analysis.navigation.candidates import Candidates
from analysis.navigation.collision import Predicted

__all__ = [
    "REASONS",
    "SafetyDecision",
    "SafetyParams",
    "SafetyState",
    "assess",
    "choose",
    "impact_speed",
    "lateral_reach",
    "observed_acceleration",
    "rss_min_gap",
]

#: Why the safety layer overrode the cost's choice (the endpoint's ``safety.<cost>.reason``).
REASONS: dict[str, str] = {
    "rss_distance": "the cost's choice would break the RSS distance within the horizon",
    "proper_response": "the RSS distance is already violated: the ego brakes",
    "no_safe_candidate": "no candidate is safe: the one with the smallest impact speed",
}


@dataclass(frozen=True)
class SafetyParams:
    """Every number of the safety layer, with its unit.

    Attributes
    ----------
    response_s : float
        ``ρ`` [s], the ego's response time: the planner acts every 0.1 s, and one more step
        covers the Euler integration's overshoot of a braking ego (``v·dt/2``).
    a_acc : float
        ``a_acc`` [m/s²], the largest acceleration the ego may apply during ``ρ`` (the
        candidate set's largest).
    b_min : float
        ``b_min`` [m/s²], the braking the ego's proper response guarantees: its emergency stop
        brakes at 8 m/s², so ``b_min = 8``.
    b_max : float
        ``b_max`` [m/s²], the hardest braking assumed of the car ahead (about 0.8 g, a dry-road
        full stop).
    lateral_margin : float
        ``μ`` [m], lateral clearance between the bodies below which a car is in the path.
    a_lat : float
        [m/s²], lateral acceleration toward the ego another car may add during ``ρ``.
    b_lat : float
        [m/s²], lateral braking of another car after ``ρ``.
    accel_window_s : float
        [s], history over which a neighbour's acceleration is observed.
    max_observed_accel : float
        [m/s²], observed accelerations are clipped to ± this (a braking car no harder than
        ``b_max``).
    alongside_margin : float
        [m], added to the half-length sum: a car in a lane changed into is *alongside* when
        the bodies overlap along the road within this margin.
    obstacle_lateral_m : float
        [m], a car ahead closer than the RSS distance with less lateral clearance than this
        is an obstacle the fallback never accelerates toward (a car straddling the lane line
        is one, a car centred in the next lane, 1.8 m clear, is not).
    """

    response_s: float = 0.2
    a_acc: float = 2.0
    b_min: float = 8.0
    b_max: float = 8.0
    lateral_margin: float = 0.3
    a_lat: float = 0.5
    b_lat: float = 1.0
    accel_window_s: float = 0.5
    max_observed_accel: float = 8.0
    alongside_margin: float = 1.0
    obstacle_lateral_m: float = 1.0


def rss_min_gap(
    v_rear: np.ndarray | float, v_front: np.ndarray | float, p: SafetyParams = SafetyParams()
) -> np.ndarray:
    """RSS safe longitudinal distance [m] (bumper to bumper) of a rear car at ``v_rear`` [m/s]
    behind a front car at ``v_front`` [m/s] (speeds along the road, ≥ 0)."""
    vr = np.maximum(np.asarray(v_rear, dtype=np.float64), 0.0)
    vf = np.maximum(np.asarray(v_front, dtype=np.float64), 0.0)
    rho = p.response_s
    d = (
        vr * rho
        + 0.5 * p.a_acc * rho**2
        + (vr + rho * p.a_acc) ** 2 / (2.0 * p.b_min)
        - vf**2 / (2.0 * p.b_max)
    )
    return np.maximum(d, 0.0)


def lateral_reach(v_toward: np.ndarray | float, p: SafetyParams = SafetyParams()) -> np.ndarray:
    """How far [m] a car moving toward the ego at ``v_toward`` [m/s] (≤ 0: away) can still come
    laterally: RSS's lateral worst case of one car (response ``ρ`` with ``a_lat``, then
    braking at ``b_lat``)."""
    v = np.maximum(np.asarray(v_toward, dtype=np.float64), 0.0)
    rho = p.response_s
    return v * rho + 0.5 * p.a_lat * rho**2 + (v + rho * p.a_lat) ** 2 / (2.0 * p.b_lat)


def observed_acceleration(
    histories: Sequence[np.ndarray | None], p: SafetyParams = SafetyParams()
) -> np.ndarray:
    """Each neighbour's acceleration [m/s²] over its last ``accel_window_s`` of history.

    ``histories`` holds rows ``[t s, x m, y m, speed m/s]`` (or None); the least-squares slope of
    speed over time of the rows within the window, 0 without two rows spanning ≥ 0.1 s, clipped
    to ± ``max_observed_accel``.
    """
    out = np.zeros(len(histories))
    for i, h in enumerate(histories):  # ≤ 200 short arrays: selecting rows, not maths
        if h is None or len(h) < 2:
            continue
        h = np.asarray(h, dtype=np.float64)
        last = h[h[:, 0] >= h[-1, 0] - p.accel_window_s - 1e-9]
        t, v = last[:, 0], last[:, 3]
        if len(t) < 2 or t[-1] - t[0] < 0.1 - 1e-9:
            continue
        tc = t - t.mean()
        out[i] = float(np.dot(tc, v - v.mean()) / np.dot(tc, tc))
    return np.clip(out, -p.max_observed_accel, p.max_observed_accel)


@dataclass(frozen=True)
class SafetyState:
    """The safety layer's view of a scene (:func:`assess`).

    Attributes
    ----------
    admissible : ndarray of bool, shape (K,)
        RSS-admissible candidates (module docstring).
    violated_now : ndarray of bool, shape (N,)
        Neighbours in the ego's path ahead closer than ``d_min`` now.
    leader_ahead : bool
        Some car ahead is closer than the RSS distance and laterally within
        ``obstacle_lateral_m`` of the ego, or in its path, now (the fallback does not
        accelerate toward it).
    alongside : ndarray of bool, shape (K,)
        Lane changes toward a lane holding a car alongside the ego now.
    followers : ndarray of bool, shape (N,)
        Cars behind the ego now: keeping clear of its rear is their duty (RSS), so the
        fallback's impact speeds leave them out.
    """

    admissible: np.ndarray
    violated_now: np.ndarray
    leader_ahead: bool
    alongside: np.ndarray
    followers: np.ndarray

    @property
    def emergency_now(self) -> bool:
        return bool(self.violated_now.any())


def _in_path(
    ey: np.ndarray, ew: float, pred: Predicted, p: SafetyParams, corridor: float
) -> np.ndarray:
    """(K, N, T+1): the neighbour is in the ego's path by the lateral rule, or its body
    reaches within ``corridor`` [m] of the ego's centre line (half a lane: it straddles the
    ego's lane)."""
    dy = pred.y[None, :, :] - ey[:, None, :]
    near_edge = np.abs(dy) - 0.5 * pred.width[None, :, None]
    gap = near_edge - 0.5 * ew
    # lateral speed toward the ego: positive when it moves against the sign of dy
    toward = -np.sign(dy) * pred.vy[None, :, :]
    return (gap < p.lateral_margin + lateral_reach(toward, p)) | (near_edge < corridor)


def assess(
    cands: Candidates,
    ego_length: float,
    ego_width: float,
    pred: Predicted,
    p: SafetyParams,
    lane_width: float,
) -> SafetyState:
    """RSS admissibility of every candidate against the predicted neighbours (a car whose body
    reaches within half a lane of the ego's centre line is in its path too).

    Admissibility examines only the neighbours that come within reach along the road (exact: a
    car never closer than the largest RSS distance plays no part); the state now, every one."""
    st = cands.states
    k = st.x.shape[0]
    n = pred.x.shape[0]
    if n == 0:
        none = np.zeros(0, dtype=bool)
        return SafetyState(np.ones(k, dtype=bool), none, False, np.zeros(k, dtype=bool), none)
    corridor = 0.5 * lane_width
    lo, hi = st.x.min(axis=0), st.x.max(axis=0)  # the ego's extent over candidates, per step
    apart = np.maximum(np.maximum(lo - pred.x, pred.x - hi), 0.0) - 0.5 * (
        ego_length + pred.length[:, None]
    )
    v_top = max(float(st.v.max()), float(pred.speed.max()))
    near = apart.min(axis=1) < float(rss_min_gap(v_top, 0.0, p))
    admissible = _admissible(cands, ego_length, ego_width, pred.subset(near), p, corridor)
    # the state now (step 0 of the first candidate: the same for all)
    now = Predicted(pred.x[:, :1], pred.y[:, :1], pred.length, pred.width,
                    pred.speed[:, :1], pred.vy[:, :1], pred.heading)  # fmt: skip
    x0, y0, v0 = float(st.x[0, 0]), float(st.y[0, 0]), float(st.v[0, 0])
    path0 = _in_path(st.y[:1, :1], ego_width, now, p, corridor)[0, :, 0]
    dx0 = pred.x[:, 0] - x0
    gap0 = np.abs(dx0) - 0.5 * (ego_length + pred.length)
    short0 = (dx0 > 0) & (gap0 < rss_min_gap(v0, pred.speed[:, 0], p))
    violated_now = path0 & short0
    dy0 = np.abs(pred.y[:, 0] - y0) - 0.5 * (ego_width + pred.width)
    leader_ahead = bool(((path0 & (dx0 > 0)) | (short0 & (dy0 < p.obstacle_lateral_m))).any())
    # a car alongside now (bodies overlap along the road) in the lane a candidate moves to
    beside = (gap0 < p.alongside_margin) & (dy0 >= 0)
    side = np.sign(pred.y[:, 0] - y0)
    alongside = np.array(
        [bool(o != 0 and (beside & (side == np.sign(o))).any()) for o in cands.lane_offset]
    )
    followers = dx0 < 0
    return SafetyState(admissible, violated_now, leader_ahead, alongside, followers)


def _admissible(
    cands: Candidates,
    ego_length: float,
    ego_width: float,
    pred: Predicted,
    p: SafetyParams,
    corridor: float,
) -> np.ndarray:
    """Rule 3 of the module docstring per candidate, (K,)."""
    st = cands.states
    if pred.x.shape[0] == 0:
        return np.ones(st.x.shape[0], dtype=bool)
    path = _in_path(st.y, ego_width, pred, p, corridor)  # (K, N, T+1)
    dx = pred.x[None, :, :] - st.x[:, None, :]
    gap = np.abs(dx) - 0.5 * (ego_length + pred.length[None, :, None])
    v_e = st.v[:, None, :]
    v_n = pred.speed[None, :, :]
    short_ahead = path & (dx > 0) & (gap < rss_min_gap(v_e, v_n, p))
    # proper response: braking at b_min or harder over the step, or standing still
    brake = np.concatenate([st.accel, st.accel[:, -1:]], axis=1) <= -p.b_min + 1e-9
    excused = brake | (st.v <= 1e-9)
    bad = (short_ahead & ~excused[:, None, :]).any(axis=(1, 2))
    # the ego must not cut in: a car behind whose path the ego enters keeps d_min to it
    entered = path & ~path[:, :, :1] & (dx < 0)
    bad |= (entered & (gap < rss_min_gap(v_n, v_e, p))).any(axis=(1, 2))
    return ~bad


def impact_speed(
    cands: Candidates,
    ego_length: float,
    ego_width: float,
    pred: Predicted,
    ignore: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Speed [m/s] of the first contact of the bare rectangles (relative speed, 0 if none)
    and its step (``T + 1`` if none), per candidate; neighbours flagged in ``ignore`` (the
    cars behind the ego now) are left out."""
    st = cands.states
    k, steps = st.x.shape
    if ignore is not None and ignore.any():
        pred = pred.subset(~ignore)
    if pred.x.shape[0] == 0:
        return np.zeros(k), np.full(k, steps)
    c, s = np.abs(np.cos(st.psi)), np.abs(np.sin(st.psi))
    hx = 0.5 * (ego_length * c + ego_width * s)[:, None, :]
    hy = 0.5 * (ego_length * s + ego_width * c)[:, None, :]
    hit = (np.abs(pred.x[None] - st.x[:, None]) < hx + 0.5 * pred.length[None, :, None]) & (
        np.abs(pred.y[None] - st.y[:, None]) < hy + 0.5 * pred.width[None, :, None]
    )  # (K, N, T+1)
    any_t = hit.any(axis=1)
    first = np.where(any_t.any(axis=1), any_t.argmax(axis=1), steps)
    speed = np.zeros(k)
    i = np.flatnonzero(first < steps)
    if i.size:
        t = first[i]
        j = hit[i, :, t].argmax(axis=1)  # the first neighbour touched at that step
        rvx = st.v[i, t] * np.cos(st.psi[i, t]) - pred.speed[j, t] * np.cos(pred.heading[j])
        rvy = st.v[i, t] * np.sin(st.psi[i, t]) - pred.vy[j, t]
        speed[i] = np.hypot(rvx, rvy)
    return speed, first


@dataclass(frozen=True)
class SafetyDecision:
    """What the safety layer made of one cost's ranking.

    Attributes
    ----------
    chosen : int
        The candidate the ego drives.
    cost_choice : int
        The cheapest feasible, collision-free candidate (the cost's own choice; the cheapest
        feasible one when none is collision-free).
    reason : str or None
        A key of :data:`REASONS` when ``chosen != cost_choice`` or the fallback chose.
    emergency : bool
        The RSS distance is violated now, or no candidate is safe.
    """

    chosen: int
    cost_choice: int
    reason: str | None
    emergency: bool

    @property
    def overridden(self) -> bool:
        return self.chosen != self.cost_choice


def _cheapest(total: np.ndarray, mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[np.argmin(total[mask])])


def choose(
    total: np.ndarray,
    cands: Candidates,
    collision_free: np.ndarray,
    state: SafetyState,
    impact: tuple[np.ndarray, np.ndarray] | None,
    p: SafetyParams = SafetyParams(),
) -> SafetyDecision:
    """The candidate to drive under one cost (module docstring).

    ``impact`` (:func:`impact_speed`) is needed only when no candidate is safe; pass None to
    have it reported as missing (the caller computes it lazily).
    """
    feasible = cands.feasible
    ok = feasible & collision_free
    cost_choice = _cheapest(total, ok if ok.any() else (feasible if feasible.any() else ~feasible))
    safe = ok & state.admissible
    if safe.any():
        chosen = _cheapest(total, safe)
        reason = None
        if chosen != cost_choice:
            reason = "proper_response" if state.emergency_now else "rss_distance"
        return SafetyDecision(chosen, cost_choice, reason, state.emergency_now)
    if impact is None:
        raise InputError("no candidate is safe: the impact speeds are needed")
    chosen = _fallback(total, cands, ok, state, impact, p)
    return SafetyDecision(chosen, cost_choice, "no_safe_candidate", True)


def _fallback(
    total: np.ndarray,
    cands: Candidates,
    ok: np.ndarray,
    state: SafetyState,
    impact: tuple[np.ndarray, np.ndarray],
    p: SafetyParams,
) -> int:
    """Braking at ``b_min`` when the RSS distance is violated now (the proper response comes
    first); collision-free before colliding; never into a car alongside; never accelerating
    toward a car ahead; then the smallest impact speed, keeping the lane, the later contact,
    the cost."""
    pool = cands.feasible.copy() if cands.feasible.any() else np.ones_like(ok)
    a0 = cands.states.accel[:, 0]
    rules = (
        a0 <= -p.b_min + 1e-9 if state.emergency_now else np.ones_like(pool),  # brake
        ok,  # collision-free (margins included) before colliding
        ~state.alongside,  # never into a car alongside
        ~(state.leader_ahead & (a0 > 0)),  # never accelerate toward a car ahead
    )
    for rule in rules:  # each rule applies unless it would leave nothing
        if (pool & rule).any():
            pool &= rule
    speed, step = impact
    idx = np.flatnonzero(pool)
    # lexicographic: impact speed (0.1 m/s resolution), keeping the lane (braking in the
    # lane is the proper response), the later contact, the cost
    keep = np.abs(cands.lane_offset[idx]) > 0
    order = np.lexsort((total[idx], -step[idx], keep, np.round(speed[idx], 1)))
    return int(idx[order[0]])
