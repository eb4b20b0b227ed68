"""Safety, efficiency and comfort metrics of one episode: pure functions and an accumulator.

Per planner step, :func:`step_conflicts` reduces the scene to the ego's two longitudinal
conflicts: the nearest vehicle *in its path* ahead (its leader) and behind (its follower).
"In path" = the bodies overlap laterally, ``|dy| < (w_ego + w_n) / 2`` (a weaver drifting
0.7 m inside the ego's lane is in path, a car centred in the next lane is not, a car half-way
through a lane change into the ego's lane is). For each conflict, with ``gap`` the
bumper-to-bumper distance [m] and ``v_f``, ``v_l`` the follower's and leader's speeds:

- time-to-collision ``TTC = gap / (v_f - v_l)`` when closing (``v_f > v_l``), else infinite;
- time headway ``THW = gap / v_f`` (of the ego when it follows, of the follower behind it);
- deceleration rate to avoid a crash ``DRAC = (v_f - v_l)² / (2 gap)`` when closing, else 0.

Episode metrics from the per-step series (``dt`` the step [s]; Minderhoud & Bovy 2001, "Extended
time-to-collision measures for road traffic safety assessment", Accid. Anal. Prev. 33(1)):

- ``TET(T*) = Σ dt · [TTC(t) < T*]`` and ``TIT(T*) = Σ (T* - TTC(t)) · dt`` over steps with
  ``TTC(t) < T*``, ego-centric: ``TTC(t)`` is the smaller of the leader's and the follower's
  (w.r.t. *everyone*), or of those of the two that are high-risk (w.r.t. *high-risk* drivers);
- ``exposure_high_risk_s``: seconds in which a high-risk leader or follower is at
  ``TTC < 3 s`` or at ``THW < 1 s``. TET alone misses a tailgater at equal speed (no closing
  speed, infinite TTC); the headway alone misses a closing weaver; ``exposure_all_s``: the same
  rule applied to every leader and follower, whatever its type, so a policy cannot lower its
  exposure by tailgating drivers who are not labelled risky;
- the share of time with ``THW < 1 s`` (the ego following anyone; the ego followed by a
  high-risk driver); the largest DRAC; the time a high-risk driver is within ``d_t`` in the
  effective distance of :mod:`analysis.navigation.costs`;
- collisions: rectangle overlaps of the ego with anyone, counted as events (rising edges), and
  split by fault at the step the contact starts (:func:`contact_at_fault`): the ego's front
  or side entered the other car, or the ego was closer than the RSS distance behind it in the
  second before (``collisions_ego_at_fault``); else it was hit from behind or from the side
  while keeping the rule (``collisions_not_at_fault``);
- the safety layer: seconds in emergency, seconds closer than the RSS distance behind a car in
  the path, and the share of steps in which it overrode the cost's choice;
- mean speed, progress along the road, lane changes (counted once the ego's centre is within a
  quarter lane of the new lane's centre, so a drift over a line and back is not a change);
- comfort against nuPlan's ``ego_is_comfortable`` bounds (motional/nuplan-devkit,
  ``nuplan/planning/script/config/common/simulation_metric/low_level/*.yaml``): longitudinal
  acceleration in [-4.05, 2.40] m/s², |lateral acceleration| ≤ 4.89 m/s², |yaw rate| ≤
  0.95 rad/s, |yaw acceleration| ≤ 1.93 rad/s², |longitudinal jerk| ≤ 4.13 m/s³, |jerk| ≤
  8.37 m/s³, derivatives by nuPlan's Savitzky-Golay filter (window 5, order 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import savgol_filter

from analysis.errors import InputError
from analysis.navigation.closed_loop.config import MetricParams
from analysis.navigation.costs import effective_distance
from analysis.road import Road

__all__ = [
    "Conflicts",
    "MetricsAccumulator",
    "comfort",
    "contact_at_fault",
    "count_lane_changes",
    "count_events",
    "drac",
    "episode_metrics",
    "step_conflicts",
    "tet",
    "rectangles_overlap",
    "tit",
    "ttc",
    "ttc_histogram",
]


def rectangles_overlap(
    ego: tuple[float, float, float, float, float],
    nx: np.ndarray,
    ny: np.ndarray,
    npsi: np.ndarray,
    nlen: np.ndarray,
    nwid: np.ndarray,
) -> np.ndarray:
    """Exact overlap (separating axes) of the ego's rectangle ``(x, y, heading, length,
    width)`` with ``n`` others (centres [m], headings [rad], sizes [m]); no margin."""
    ex, ey, epsi, el, ew = ego
    nx, ny, npsi = (np.asarray(a, dtype=np.float64) for a in (nx, ny, npsi))
    nl, nw = np.asarray(nlen, dtype=np.float64), np.asarray(nwid, dtype=np.float64)
    dx, dy = nx - ex, ny - ey
    ce, se = math.cos(epsi), math.sin(epsi)
    cn, sn = np.cos(npsi), np.sin(npsi)
    sep = np.zeros(nx.shape, dtype=bool)
    for ax, ay in ((ce, se), (-se, ce), (cn, sn), (-sn, cn)):  # the four candidate axes
        centre = np.abs(dx * ax + dy * ay)
        r_e = el / 2 * np.abs(ce * ax + se * ay) + ew / 2 * np.abs(-se * ax + ce * ay)
        r_n = nl / 2 * np.abs(cn * ax + sn * ay) + nw / 2 * np.abs(-sn * ax + cn * ay)
        sep |= centre > r_e + r_n
    return ~sep


def ttc(gap: np.ndarray, v_follower: np.ndarray, v_leader: np.ndarray) -> np.ndarray:
    """``gap / (v_f - v_l)`` where closing, ``inf`` otherwise (gap [m] clipped at 0)."""
    gap = np.maximum(np.asarray(gap, dtype=np.float64), 0.0)
    closing = np.asarray(v_follower, dtype=np.float64) - np.asarray(v_leader, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(closing > 0, gap / np.where(closing > 0, closing, 1.0), np.inf)


def drac(gap: np.ndarray, v_follower: np.ndarray, v_leader: np.ndarray) -> np.ndarray:
    """``(v_f - v_l)² / (2 gap)`` where closing, 0 otherwise [m/s²] (gap floored at 1 cm)."""
    gap = np.maximum(np.asarray(gap, dtype=np.float64), 0.01)
    closing = np.asarray(v_follower, dtype=np.float64) - np.asarray(v_leader, dtype=np.float64)
    return np.where(closing > 0, closing**2 / (2.0 * gap), 0.0)


def tet(ttc_series: np.ndarray, threshold_s: float, dt: float) -> float:
    """Time exposed TTC: ``Σ dt · [TTC < T*]`` [s]."""
    return float(dt * np.count_nonzero(np.asarray(ttc_series) < threshold_s))


def tit(ttc_series: np.ndarray, threshold_s: float, dt: float) -> float:
    """Time integrated TTC: ``Σ (T* - TTC) dt`` over steps with ``TTC < T*`` [s²]."""
    s = np.asarray(ttc_series, dtype=np.float64)
    below = s < threshold_s
    return float(dt * np.sum(threshold_s - s[below]))


def count_events(flags: np.ndarray) -> int:
    """Number of rising edges of a boolean series (an event lasting several steps counts once)."""
    f = np.asarray(flags, dtype=bool)
    if f.size == 0:
        return 0
    return int(f[0]) + int(np.count_nonzero(f[1:] & ~f[:-1]))


def count_lane_changes(y: np.ndarray, lane_width: float, lanes: int) -> int:
    """Lane changes of a lateral trace ``y`` [m]: the lane holding the centre changes, and the
    change counts once the centre is within a quarter lane of the new lane's centre."""
    y = np.asarray(y, dtype=np.float64)
    if y.size == 0:
        return 0
    road = Road(lanes=lanes, lane_width=lane_width)
    lane = road.lane_of(y)
    settled = lane[np.abs(y - road.lane_centre(lane)) < lane_width / 4]
    # the settled lanes in order: a change is a step between consecutive settled lanes (and
    # from the starting lane to the first settled one)
    seq = np.r_[lane[0], settled]
    return int(np.count_nonzero(np.diff(seq) != 0))


def ttc_histogram(ttc_series: np.ndarray, edges: tuple[float, ...], dt: float) -> np.ndarray:
    """Seconds spent with TTC in each bin ``[e_i, e_i+1)``, the last bin ``[e_last, inf)``
    finite TTC only (infinite = not closing, not counted)."""
    s = np.asarray(ttc_series, dtype=np.float64)
    s = s[np.isfinite(s)]
    bounds = np.r_[np.asarray(edges, dtype=np.float64), np.inf]
    counts, _ = np.histogram(s, bins=bounds)
    return dt * counts.astype(np.float64)


@dataclass(frozen=True)
class Conflicts:
    """The ego's leader and follower in its path at one step (NaN / inf / False when none)."""

    lead_gap: float
    lead_speed: float
    lead_high_risk: bool
    follow_gap: float
    follow_speed: float
    follow_high_risk: bool
    min_distance_high_risk: float  # effective distance to the nearest high-risk driver [m]
    overlap: bool  # the ego's rectangle overlaps someone's
    at_fault: bool = False  # the overlap is the ego's doing (contact_at_fault)
    emergency: bool = False  # the safety layer was in an emergency
    overridden: bool = False  # the safety layer overrode the cost's choice
    rss_short: bool = False  # the ego was closer than the RSS distance behind someone


def step_conflicts(
    ego: tuple[float, float, float, float, float],
    nx: np.ndarray,
    ny: np.ndarray,
    nv: np.ndarray,
    nlen: np.ndarray,
    nwid: np.ndarray,
    high_risk: np.ndarray,
    *,
    lateral_scale: float,
    overlap: bool = False,
) -> Conflicts:
    """The ego's conflicts at one step.

    Parameters
    ----------
    ego : (x, y, speed, length, width)
        Ego centre [m], speed [m/s], size [m].
    nx, ny, nv, nlen, nwid : ndarray of shape (n,)
        Neighbours' centres [m], speeds [m/s] and sizes [m].
    high_risk : ndarray of bool, shape (n,)
    lateral_scale : float
        κ of the effective distance.
    overlap : bool
        Whether the ego's rectangle overlaps a neighbour's (computed by the caller with the
        exact separating-axis test of the headings).
    """
    ex, ey, ev, el, ew = ego
    nx, ny = np.asarray(nx, float), np.asarray(ny, float)
    dx, dy = nx - ex, ny - ey
    in_path = np.abs(dy) < (ew + np.asarray(nwid, float)) / 2
    gap = np.abs(dx) - (el + np.asarray(nlen, float)) / 2
    hr = np.asarray(high_risk, dtype=bool)

    def nearest(mask: np.ndarray) -> int:
        idx = np.flatnonzero(mask)
        return -1 if idx.size == 0 else int(idx[np.argmin(gap[idx])])

    lead = nearest(in_path & (dx > 0))
    follow = nearest(in_path & (dx <= 0))
    d_hr = effective_distance(dx[hr], dy[hr], lateral_scale)
    return Conflicts(
        lead_gap=float(gap[lead]) if lead >= 0 else np.inf,
        lead_speed=float(nv[lead]) if lead >= 0 else np.nan,
        lead_high_risk=bool(hr[lead]) if lead >= 0 else False,
        follow_gap=float(gap[follow]) if follow >= 0 else np.inf,
        follow_speed=float(nv[follow]) if follow >= 0 else np.nan,
        follow_high_risk=bool(hr[follow]) if follow >= 0 else False,
        min_distance_high_risk=float(d_hr.min()) if d_hr.size else np.inf,
        overlap=bool(overlap),
    )


def contact_at_fault(
    ego: tuple[float, float, float, float, float],
    other: tuple[float, float, float, float, float],
    *,
    ego_cut_in: bool,
    ego_rss_short: bool,
) -> bool:
    """Whether a contact between the ego and another car is the ego's doing.

    ``ego`` and ``other`` are ``(x, y, vy, length, width)``: centres [m], lateral velocities
    [m/s], sizes [m]. The contact is *longitudinal* when the bodies overlap less along the road
    than across it. In a longitudinal contact the ego is at fault when its front hits a car
    ahead, when it is hit from behind after changing into that car's lane (``ego_cut_in``) or
    after being closer than the RSS distance behind it (``ego_rss_short``); in a side contact
    when it moved toward the other car (faster than 0.05 m/s) at least as fast as the other
    moved toward it.
    """
    ex, ey, evy, el, ew = ego
    ox, oy, ovy, ol, ow = other
    pen_x = 0.5 * (el + ol) - abs(ox - ex)
    pen_y = 0.5 * (ew + ow) - abs(oy - ey)
    if pen_x < pen_y:  # front or rear
        return ox > ex or ego_cut_in or ego_rss_short
    side = 1.0 if oy >= ey else -1.0  # where the other car is, across the road
    ego_toward, other_toward = evy * side, -ovy * side
    # a side contact is the ego's when it moves toward the other car (more than 5 cm/s) at
    # least as fast as the other moves toward it; a stopped or straight ego that is hit is not
    return ego_toward > 0.05 and ego_toward >= other_toward


def comfort(psi: np.ndarray, v: np.ndarray, dt: float, p: MetricParams) -> dict[str, float]:
    """Largest comfort quantities of an ego trace and whether all are within nuPlan's bounds.

    ``psi`` [rad] heading, ``v`` [m/s] speed at each step.
    """
    v = np.asarray(v, dtype=np.float64)
    psi = np.unwrap(np.asarray(psi, dtype=np.float64))
    w = p.savgol_window
    if v.size < w:
        return {
            "max_lon_accel_mps2": np.nan,
            "min_lon_accel_mps2": np.nan,
            "max_abs_lat_accel_mps2": np.nan,
            "max_abs_yaw_rate_radps": np.nan,
            "max_abs_lon_jerk_mps3": np.nan,
            "comfortable": np.nan,
        }

    def deriv(s: np.ndarray, order: int = 1) -> np.ndarray:
        return savgol_filter(s, w, p.savgol_order, deriv=order, delta=dt)

    a_lon = deriv(v)
    yaw_rate = deriv(psi)
    yaw_accel = deriv(psi, 2)
    a_lat = v * yaw_rate
    j_lon = deriv(a_lon)
    j_lat = deriv(a_lat)
    j_mag = np.hypot(j_lon, j_lat)
    ok = (
        a_lon.max() <= p.max_lon_accel
        and a_lon.min() >= p.min_lon_accel
        and np.abs(a_lat).max() <= p.max_abs_lat_accel
        and np.abs(yaw_rate).max() <= p.max_abs_yaw_rate
        and np.abs(yaw_accel).max() <= p.max_abs_yaw_accel
        and np.abs(j_lon).max() <= p.max_abs_lon_jerk
        and j_mag.max() <= p.max_abs_mag_jerk
    )
    return {
        "max_lon_accel_mps2": float(a_lon.max()),
        "min_lon_accel_mps2": float(a_lon.min()),
        "max_abs_lat_accel_mps2": float(np.abs(a_lat).max()),
        "max_abs_yaw_rate_radps": float(np.abs(yaw_rate).max()),
        "max_abs_lon_jerk_mps3": float(np.abs(j_lon).max()),
        "comfortable": float(ok),
    }


def episode_metrics(
    *,
    dt: float,
    ego_x: np.ndarray,
    ego_y: np.ndarray,
    ego_psi: np.ndarray,
    ego_v: np.ndarray,
    conflicts: list[Conflicts],
    lane_width: float,
    lanes: int,
    params: MetricParams,
) -> dict[str, float]:
    """Every metric of an episode from its per-step ego trace and conflicts (see module doc)."""
    p = params
    ev = np.asarray(ego_v, dtype=np.float64)
    n = len(conflicts)
    if n != ev.size:
        raise InputError(f"need one conflict record per step; got {n} for {ev.size} steps")
    col = {f: np.array([getattr(c, f) for c in conflicts]) for f in Conflicts.__dataclass_fields__}
    lead_gap, lead_v = col["lead_gap"].astype(float), col["lead_speed"].astype(float)
    fol_gap, fol_v = col["follow_gap"].astype(float), col["follow_speed"].astype(float)
    lead_hr, fol_hr = col["lead_high_risk"].astype(bool), col["follow_high_risk"].astype(bool)
    has_lead, has_fol = np.isfinite(lead_gap), np.isfinite(fol_gap)
    with np.errstate(invalid="ignore"):
        ttc_lead = np.where(has_lead, ttc(np.where(has_lead, lead_gap, 0), ev, lead_v), np.inf)
        ttc_fol = np.where(has_fol, ttc(np.where(has_fol, fol_gap, 0), fol_v, ev), np.inf)
        drac_lead = np.where(has_lead, drac(np.where(has_lead, lead_gap, 1), ev, lead_v), 0.0)
        drac_fol = np.where(has_fol, drac(np.where(has_fol, fol_gap, 1), fol_v, ev), 0.0)
        # headways: of the ego behind its leader, of the follower behind the ego
        thw_lead = np.where(has_lead & (ev > 0), lead_gap / np.maximum(ev, 1e-9), np.inf)
        thw_fol = np.where(
            has_fol & (fol_v > 0), fol_gap / np.maximum(np.nan_to_num(fol_v), 1e-9), np.inf
        )
    ttc_all = np.minimum(ttc_lead, ttc_fol)
    ttc_hr = np.minimum(np.where(lead_hr, ttc_lead, np.inf), np.where(fol_hr, ttc_fol, np.inf))
    close_lead = has_lead & ((ttc_lead < p.exposure_ttc_s) | (thw_lead < p.exposure_headway_s))
    close_fol = has_fol & ((ttc_fol < p.exposure_ttc_s) | (thw_fol < p.exposure_headway_s))
    exposed = (lead_hr & close_lead) | (fol_hr & close_fol)
    duration = dt * n
    overlap = col["overlap"].astype(bool)
    onset = overlap & ~np.r_[False, overlap[:-1]]
    at_fault = int(np.count_nonzero(onset & col["at_fault"].astype(bool)))
    out: dict[str, float] = {
        "collisions": float(count_events(overlap)),
        "collisions_ego_at_fault": float(at_fault),
        "collisions_not_at_fault": float(count_events(overlap) - at_fault),
        "emergency_s": float(dt * np.count_nonzero(col["emergency"].astype(bool))),
        "rss_short_s": float(dt * np.count_nonzero(col["rss_short"].astype(bool))),
        "share_overridden": float(np.mean(col["overridden"].astype(bool))) if n else np.nan,
        "min_ttc_s": float(min(ttc_all.min(initial=np.inf), p.ttc_cap_s)),
        "min_ttc_high_risk_s": float(min(ttc_hr.min(initial=np.inf), p.ttc_cap_s)),
    }
    for t_star in p.ttc_thresholds_s:
        tag = f"{t_star:g}".replace(".", "")
        out[f"tet{tag}_high_risk_s"] = tet(ttc_hr, t_star, dt)
        out[f"tit{tag}_high_risk_s2"] = tit(ttc_hr, t_star, dt)
        out[f"tet{tag}_all_s"] = tet(ttc_all, t_star, dt)
        out[f"tit{tag}_all_s2"] = tit(ttc_all, t_star, dt)
    out["exposure_high_risk_s"] = float(dt * np.count_nonzero(exposed))
    out["exposure_all_s"] = float(dt * np.count_nonzero(close_lead | close_fol))
    out["share_thw_lt1_following"] = float(np.mean(thw_lead < p.headway_s)) if n else np.nan
    out["share_thw_lt1_followed_by_high_risk"] = (
        float(np.mean(fol_hr & (thw_fol < p.headway_s))) if n else np.nan
    )
    out["max_drac_mps2"] = float(max(drac_lead.max(initial=0.0), drac_fol.max(initial=0.0)))
    out["time_within_dt_s"] = float(
        dt * np.count_nonzero(col["min_distance_high_risk"].astype(float) < p.d_t)
    )
    out["mean_speed_mps"] = float(ev.mean()) if n else np.nan
    out["progress_m"] = float(ego_x[-1] - ego_x[0]) if n else np.nan
    out["lane_changes"] = float(count_lane_changes(ego_y, lane_width, lanes))
    out["duration_controlled_s"] = duration
    for lo, secs in zip(p.ttc_bins_s, ttc_histogram(ttc_all, p.ttc_bins_s, dt), strict=True):
        out[f"ttc_hist_ge{lo:g}_s"] = float(secs)
    out.update(comfort(ego_psi, ev, dt, p))
    return out


@dataclass
class MetricsAccumulator:
    """Collects one episode's per-step ego states and conflicts; :meth:`result` measures."""

    dt: float
    lane_width: float
    lanes: int
    params: MetricParams
    ego_x: list[float] = field(default_factory=list)
    ego_y: list[float] = field(default_factory=list)
    ego_psi: list[float] = field(default_factory=list)
    ego_v: list[float] = field(default_factory=list)
    conflicts: list[Conflicts] = field(default_factory=list)

    def add(self, ego: tuple[float, float, float, float], conflicts: Conflicts) -> None:
        """One step: ego ``(x, y, heading, speed)`` and its conflicts."""
        x, y, psi, v = ego
        self.ego_x.append(x)
        self.ego_y.append(y)
        self.ego_psi.append(psi)
        self.ego_v.append(v)
        self.conflicts.append(conflicts)

    def result(self) -> dict[str, float]:
        return episode_metrics(
            dt=self.dt,
            ego_x=np.array(self.ego_x),
            ego_y=np.array(self.ego_y),
            ego_psi=np.array(self.ego_psi),
            ego_v=np.array(self.ego_v),
            conflicts=self.conflicts,
            lane_width=self.lane_width,
            lanes=self.lanes,
            params=self.params,
        )
