"""Closed-loop metrics against hand-computed values on synthetic traces (no SUMO)."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.navigation.closed_loop.config import MetricParams
from analysis.navigation.closed_loop.metrics import (
    Conflicts,
    comfort,
    contact_at_fault,
    count_events,
    count_lane_changes,
    drac,
    episode_metrics,
    rectangles_overlap,
    step_conflicts,
    tet,
    tit,
    ttc,
    ttc_histogram,
)

DT = 0.1
P = MetricParams()
EGO_L, EGO_W = 4.8, 1.9
LW = 3.7


def _episode(conflicts: list[Conflicts], v: float | np.ndarray = 25.0) -> dict[str, float]:
    n = len(conflicts)
    ev = np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
    x = np.cumsum(ev) * DT
    return episode_metrics(
        dt=DT, ego_x=x, ego_y=np.full(n, 5.55), ego_psi=np.zeros(n), ego_v=ev,
        conflicts=conflicts, lane_width=LW, lanes=3, params=P,
    )  # fmt: skip


def _c(**kw: object) -> Conflicts:
    base: dict[str, object] = dict(
        lead_gap=np.inf, lead_speed=np.nan, lead_high_risk=False, follow_gap=np.inf,
        follow_speed=np.nan, follow_high_risk=False, min_distance_high_risk=np.inf, overlap=False,
    )  # fmt: skip
    base.update(kw)
    return Conflicts(**base)  # type: ignore[arg-type]


def test_ttc_and_drac_closed_forms() -> None:
    # 20 m gap, follower 30 m/s, leader 25 m/s: TTC 4 s, DRAC 25 / 40 = 0.625 m/s²
    assert ttc(np.array([20.0]), np.array([30.0]), np.array([25.0]))[0] == pytest.approx(4.0)
    assert drac(np.array([20.0]), np.array([30.0]), np.array([25.0]))[0] == pytest.approx(0.625)
    # not closing: infinite TTC, zero DRAC (also at equal speed)
    assert np.isinf(ttc(np.array([5.0, 5.0]), np.array([25.0, 25.0]), np.array([30.0, 25.0]))).all()
    assert drac(np.array([5.0]), np.array([25.0]), np.array([25.0]))[0] == 0.0


def test_tet_and_tit_minderhoud_bovy() -> None:
    # TTC series 4, 2.5, 1.0, 0.5, inf with T* = 3 s: below on 3 steps
    s = np.array([4.0, 2.5, 1.0, 0.5, np.inf])
    assert tet(s, 3.0, DT) == pytest.approx(0.3)
    # TIT = (3 - 2.5 + 3 - 1 + 3 - 0.5) * 0.1 = 0.5 s²
    assert tit(s, 3.0, DT) == pytest.approx(0.5)
    assert tet(s, 1.5, DT) == pytest.approx(0.2)
    assert tit(s, 1.5, DT) == pytest.approx((0.5 + 1.0) * DT)


def test_closing_weaver_episode_by_hand() -> None:
    """A high-risk leader 30 m ahead, closing at 5 m/s for 2 s (gap 30 -> 20 m), ego at 25 m/s.

    TTC(t) = gap / 5 = 6 - t; below 3 s never (gap >= 20 m -> TTC >= 4 s) ... so the closing
    continues to 10 m: 40 steps, gap_k = 30 - 0.5 k, TTC_k = 6 - 0.1 k.
    """
    gaps = 30.0 - 0.5 * np.arange(41)  # 30 .. 10 m
    conf = [
        _c(lead_gap=g, lead_speed=20.0, lead_high_risk=True, min_distance_high_risk=g + 4.8)
        for g in gaps
    ]
    m = _episode(conf, v=25.0)
    ttc_k = gaps / 5.0  # 6 .. 2 s
    assert m["min_ttc_s"] == pytest.approx(2.0)
    assert m["min_ttc_high_risk_s"] == pytest.approx(2.0)
    below3 = ttc_k < 3.0  # k = 31..40: 10 steps
    assert below3.sum() == 10
    assert m["tet3_high_risk_s"] == pytest.approx(1.0)
    assert m["tit3_high_risk_s2"] == pytest.approx(DT * np.sum(3.0 - ttc_k[below3]))
    assert m["tet3_all_s"] == m["tet3_high_risk_s"]
    # headway gap / 25 < 1 s when gap < 25 m: k >= 11 -> 30 steps of 41
    assert m["share_thw_lt1_following"] == pytest.approx(30 / 41)
    # exposure: TTC < 3 s (10 steps) or THW < 1 s (30 steps, a superset) -> 3.0 s
    assert m["exposure_high_risk_s"] == pytest.approx(3.0)
    # DRAC grows as the gap closes: 25 / (2 * 10) at the end
    assert m["max_drac_mps2"] == pytest.approx(25.0 / 20.0)
    # within d_t = 15 m: g + 4.8 < 15 -> g < 10.2: only the last step (g = 10)
    assert m["time_within_dt_s"] == pytest.approx(0.1)
    assert m["collisions"] == 0


def test_equal_speed_tailgater_is_exposed_through_headway_not_ttc() -> None:
    """A high-risk follower 7 m behind at the ego's speed for 5 s: no closing, so TTC is
    infinite and TET is 0, but its headway 7 / 28 = 0.25 s < 1 s is exposure all the time."""
    n = 50
    conf = [
        _c(follow_gap=7.0, follow_speed=28.0, follow_high_risk=True, min_distance_high_risk=11.8)
        for _ in range(n)
    ]
    m = _episode(conf, v=28.0)
    assert m["tet3_high_risk_s"] == 0.0 and m["tit3_high_risk_s2"] == 0.0
    assert m["min_ttc_s"] == P.ttc_cap_s  # never closing: the cap
    assert m["exposure_high_risk_s"] == pytest.approx(5.0)
    assert m["share_thw_lt1_followed_by_high_risk"] == pytest.approx(1.0)
    assert m["share_thw_lt1_following"] == 0.0
    assert m["time_within_dt_s"] == pytest.approx(5.0)
    # the same follower, careful: headway is short but it is not high-risk -> no exposure
    careful = [_c(follow_gap=7.0, follow_speed=28.0, min_distance_high_risk=np.inf)] * n
    assert _episode(careful, v=28.0)["exposure_high_risk_s"] == 0.0
    # ... but the rule applied to everyone counts it, as it counts the high-risk one
    assert _episode(careful, v=28.0)["exposure_all_s"] == pytest.approx(5.0)
    assert m["exposure_all_s"] == pytest.approx(5.0)


def test_exposure_counts_a_closing_follower_by_ttc() -> None:
    # a high-risk follower 40 m back (headway 40/35 > 1 s) closing at 15 m/s: TTC 40/15 < 3 s
    conf = [_c(follow_gap=40.0, follow_speed=35.0, follow_high_risk=True)] * 10
    m = _episode(conf, v=20.0)
    assert m["min_ttc_high_risk_s"] == pytest.approx(40.0 / 15.0)
    assert m["exposure_high_risk_s"] == pytest.approx(1.0)
    assert m["share_thw_lt1_followed_by_high_risk"] == 0.0


def test_step_conflicts_picks_the_nearest_in_path_leader_and_follower() -> None:
    ego = (100.0, 5.55, 25.0, EGO_L, EGO_W)
    #        ahead near  ahead far   next lane   behind (weaving, 0.7 m off)
    nx = np.array([120.0, 150.0, 101.0, 90.0])
    ny = np.array([5.55, 5.55, 9.25, 6.25])
    nv = np.array([24.0, 30.0, 25.0, 26.0])
    ln = np.full(4, 4.8)
    wd = np.full(4, 1.9)
    hr = np.array([False, True, True, True])
    c = step_conflicts(ego, nx, ny, nv, ln, wd, hr, lateral_scale=5.0)
    assert c.lead_gap == pytest.approx(20.0 - 4.8) and c.lead_speed == 24.0
    assert not c.lead_high_risk
    assert c.follow_gap == pytest.approx(10.0 - 4.8) and c.follow_high_risk
    # nearest high-risk in effective distance: the weaver behind, sqrt(10² + (5·0.7)²)
    assert c.min_distance_high_risk == pytest.approx(np.hypot(10.0, 3.5))


def test_rectangles_overlap_exact() -> None:
    ego = (0.0, 0.0, 0.0, 4.8, 1.9)
    nx = np.array([4.7, 4.9, 0.0, 3.0])
    ny = np.array([0.0, 0.0, 1.85, 1.5])
    psi = np.array([0.0, 0.0, 0.0, np.pi / 4])
    got = rectangles_overlap(ego, nx, ny, psi, np.full(4, 4.8), np.full(4, 1.9))
    # 4.7 < 4.8 overlaps; 4.9 does not; 1.85 < 1.9 overlaps side by side; the rotated one
    # reaches y = 1.5 - (2.4 + 0.95) sin 45° < 0.95 at x < 2.4
    assert got.tolist() == [True, False, True, True]


def test_events_lane_changes_and_histogram() -> None:
    assert count_events(np.array([0, 1, 1, 0, 1, 0], dtype=bool)) == 2
    assert count_events(np.array([1, 1], dtype=bool)) == 1
    # lane 2 -> 1 (settles), a drift to 2.1 m over the line into lane 1... and back to 2
    y = np.r_[np.full(5, 5.55), np.linspace(5.55, 1.85, 20), np.full(5, 1.85), np.full(5, 5.55)]
    assert count_lane_changes(y, LW, 3) == 2
    drift = np.r_[np.full(5, 5.55), np.full(5, 3.6), np.full(5, 5.55)]  # over the line at 3.7
    assert count_lane_changes(drift, LW, 3) == 0
    h = ttc_histogram(np.array([0.5, 1.2, 2.9, 4.0, 12.0, np.inf]), (0.0, 1.0, 3.0, 10.0), DT)
    assert h.tolist() == pytest.approx([0.1, 0.2, 0.1, 0.1])


def test_comfort_bounds_nuplan() -> None:
    t = np.arange(100) * DT
    steady = comfort(np.zeros(100), np.full(100, 25.0), DT, P)
    assert steady["comfortable"] == 1.0 and steady["max_lon_accel_mps2"] == pytest.approx(0.0)
    # braking at 5 m/s² exceeds nuPlan's -4.05 m/s²
    v = np.maximum(25.0 - 5.0 * t, 0.0)
    hard = comfort(np.zeros(100), v, DT, P)
    assert hard["comfortable"] == 0.0 and hard["min_lon_accel_mps2"] == pytest.approx(
        -5.0, abs=0.01
    )
    # constant 2 m/s² acceleration is comfortable (≤ 2.40) and its savgol derivative is exact
    v2 = 10.0 + 2.0 * t
    ok = comfort(np.zeros(100), v2, DT, P)
    assert ok["comfortable"] == 1.0 and ok["max_lon_accel_mps2"] == pytest.approx(2.0)


def test_episode_counts_collisions_as_events() -> None:
    conf = [_c(overlap=b) for b in (False, True, True, False, True)]
    assert _episode(conf)["collisions"] == 2
    with pytest.raises(ValueError, match="one conflict record per step"):
        episode_metrics(
            dt=DT, ego_x=np.zeros(2), ego_y=np.zeros(2), ego_psi=np.zeros(2),
            ego_v=np.zeros(2), conflicts=conf, lane_width=LW, lanes=3, params=P,
        )  # fmt: skip


def test_collisions_split_by_fault_at_their_onset() -> None:
    steps = ((False, False), (True, True), (True, False), (False, False), (True, False))
    conf = [_c(overlap=b, at_fault=f) for b, f in steps]
    got = _episode(conf)
    assert (got["collisions"], got["collisions_ego_at_fault"]) == (2, 1)
    assert got["collisions_not_at_fault"] == 1
    flags = [_c(emergency=e, rss_short=r, overridden=o) for e, r, o in
             ((True, True, True), (True, False, False), (False, False, False))]  # fmt: skip
    got = _episode(flags)
    assert got["emergency_s"] == pytest.approx(0.2) and got["rss_short_s"] == pytest.approx(0.1)
    assert got["share_overridden"] == pytest.approx(1 / 3)


def test_contact_fault_rules() -> None:
    ego = (0.0, 5.55, 0.0, EGO_L, EGO_W)
    ahead = (4.7, 5.55, 0.0, EGO_L, EGO_W)  # the ego's front into a car ahead
    behind = (-4.7, 5.55, 0.0, EGO_L, EGO_W)  # hit from behind
    assert contact_at_fault(ego, ahead, ego_cut_in=False, ego_rss_short=False)
    assert not contact_at_fault(ego, behind, ego_cut_in=False, ego_rss_short=False)
    assert contact_at_fault(ego, behind, ego_cut_in=True, ego_rss_short=False)  # it cut in
    assert contact_at_fault(ego, behind, ego_cut_in=False, ego_rss_short=True)
    # side contacts: whoever moves toward the other (a car on the right, +y)
    side = (1.0, 5.55 + 1.85, 0.0, EGO_L, EGO_W)
    drifting = (0.0, 5.55, 0.5, EGO_L, EGO_W)  # the ego moves right, into it
    assert contact_at_fault(drifting, side, ego_cut_in=False, ego_rss_short=False)
    swerving = (1.0, 5.55 + 1.85, -0.8, EGO_L, EGO_W)  # it moves left, into the ego
    assert not contact_at_fault(ego, swerving, ego_cut_in=False, ego_rss_short=False)
    # a stopped (or straight-driving) ego brushed by a passing car is not at fault, even when
    # that car, straddling the line, counted as within the RSS distance ahead
    passing = (1.0, 5.55 + 1.85, 0.0, EGO_L, EGO_W)
    assert not contact_at_fault(ego, passing, ego_cut_in=False, ego_rss_short=True)
