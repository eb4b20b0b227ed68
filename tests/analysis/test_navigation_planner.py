"""Scenes with a known right answer, and the collision property of the chosen candidate."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from analysis.navigation import (
    Ego,
    Neighbor,
    NeighborScores,
    PlannerConfig,
    PlannerRoad,
    ProximityParams,
    Scene,
    evaluate,
)

#: An aggressive driver: low safety score, high attention from every place.
AGGRESSIVE = NeighborScores(s_tdbm=-5.0, attention=(1.5, 1.5, 1.5, 0.5))
#: A careful driver: high safety score, little attention needed.
CAREFUL = NeighborScores(s_tdbm=4.0, attention=(-1.0, -1.0, -1.0, -1.5))
LW = 3.7
ROAD = PlannerRoad(lanes=3, lane_width=LW)


def three_lane_scene(*neighbors: Neighbor, lane: int = 2, speed: float = 25.0) -> Scene:
    return Scene(
        road=ROAD,
        ego=Ego(
            x=0.0, y=float(ROAD.lane_centre(lane)), speed=speed, lane=lane, desired_speed=speed
        ),
        neighbors=neighbors,
    )


def car(
    x: float, lane: int, scores: NeighborScores, speed: float = 25.0, nid: str = "7"
) -> Neighbor:
    return Neighbor(
        id=nid, x=x, y=float(ROAD.lane_centre(lane)), speed=speed, lane=lane, scores=scores
    )


def manoeuvre(ev, policy: str) -> str:  # type: ignore[no-untyped-def]
    return ev.best_id(policy).split("/")[0]


@pytest.mark.parametrize("gap", [12.0, 18.0])
def test_aggressive_car_close_ahead_tdbm_changes_lane_autonovi_stays(gap: float) -> None:
    ev = evaluate(three_lane_scene(car(gap, 2, AGGRESSIVE)))
    assert manoeuvre(ev, "tdbm") in {"left", "right"}
    assert manoeuvre(ev, "autonovi") == "keep"
    assert ev.collision_free[ev.best["tdbm"]]


@pytest.mark.parametrize("gap", [10.0, 12.0, 18.0])
def test_careful_car_close_ahead_both_stay(gap: float) -> None:
    ev = evaluate(three_lane_scene(car(gap, 2, CAREFUL)))
    assert manoeuvre(ev, "tdbm") == "keep"
    assert manoeuvre(ev, "autonovi") == "keep"


@pytest.mark.parametrize("gap", [8.0, 12.0])
def test_risky_tailgater_tdbm_moves_over(gap: float) -> None:
    ev = evaluate(three_lane_scene(car(-gap, 2, AGGRESSIVE)))
    assert manoeuvre(ev, "tdbm") in {"left", "right"}
    assert manoeuvre(ev, "autonovi") == "keep"


def test_careful_car_behind_tdbm_stays() -> None:
    ev = evaluate(three_lane_scene(car(-8.0, 2, CAREFUL)))
    assert manoeuvre(ev, "tdbm") == "keep"


def test_tdbm_moves_away_from_the_risky_side() -> None:
    """Aggressive ahead in the ego lane, a careful car in the right lane: change to the left."""
    ev = evaluate(three_lane_scene(car(12.0, 2, AGGRESSIVE), car(0.0, 3, CAREFUL, nid="8")))
    assert manoeuvre(ev, "tdbm") == "left"


def test_paper_literal_with_a_safe_driver_rewards_closeness() -> None:
    """The defect fix (2) removes: S_TDBM > 0 times positive attention, yet with negative far
    attention, the literal cost is negative near a careful car, so it pulls the ego toward it."""
    literal = PlannerConfig(proximity=ProximityParams(paper_literal=True))
    ev = evaluate(three_lane_scene(car(12.0, 2, CAREFUL)), config=literal)
    assert (ev.terms["proximity_tdbm"] < 0).all()
    fixed = evaluate(three_lane_scene(car(12.0, 2, CAREFUL)))
    assert (fixed.terms["proximity_tdbm"] > 0).all()


def test_blocked_lane_change_is_eliminated() -> None:
    """Aggressive ahead, a car beside in each free lane: a lane change survives only when it
    brakes hard enough to merge behind the car beside."""
    ev = evaluate(
        three_lane_scene(
            car(12.0, 2, AGGRESSIVE), car(0.0, 1, CAREFUL, nid="a"), car(0.0, 3, CAREFUL, nid="b")
        )
    )
    ids = ev.candidates.ids

    def accel(cid: str) -> float:
        return float(cid.split("a=")[1])

    changes = [i for i, c in enumerate(ids) if not c.startswith("keep") and accel(c) > -4]
    assert not ev.collision_free[changes].any()
    assert ev.collision_free[ev.best["tdbm"]]
    assert accel(ev.best_id("tdbm")) <= -4 or manoeuvre(ev, "tdbm") == "keep"


def test_tdbm_needs_scores_but_autonovi_does_not() -> None:
    nb = Neighbor(id="x", x=15.0, y=5.55, speed=20.0)
    with pytest.raises(ValueError, match="needs scores"):
        evaluate(three_lane_scene(nb))
    ev = evaluate(three_lane_scene(nb), policies=["autonovi"])
    assert set(ev.best) == {"autonovi"}


# --- property: the chosen candidate never collides -------------------------------------------


def _rect_overlap(cx, cy, psi, length, width, ox, oy, olen, owid) -> bool:  # type: ignore[no-untyped-def]
    """Separating-axis test of a rotated rectangle against an axis-aligned one (independent of
    the planner's conservative bound)."""
    u = np.array([np.cos(psi), np.sin(psi)])
    w = np.array([-np.sin(psi), np.cos(psi)])
    corners = np.array([cx, cy]) + np.array(
        [a * length / 2 * u + b * width / 2 * w for a in (-1, 1) for b in (-1, 1)]
    )
    other = np.array([[ox + a * olen / 2, oy + b * owid / 2] for a in (-1, 1) for b in (-1, 1)])
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), u, w):
        p, q = corners @ axis, other @ axis
        if p.max() < q.min() or q.max() < p.min():
            return False
    return True


neighbour = st.tuples(
    st.floats(-40, 60),  # x [m]
    st.integers(1, 3),  # lane
    st.floats(-1.0, 1.0),  # lateral offset in the lane [m]
    st.floats(10, 35),  # speed [m/s]
    st.floats(-6, 6),  # S_TDBM
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(neighbour, min_size=0, max_size=8), st.floats(15, 32))
def test_best_candidate_never_collides(nbrs, ego_speed) -> None:  # type: ignore[no-untyped-def]
    neighbors = []
    for i, (x, lane, off, v, s) in enumerate(nbrs):
        if abs(x) < 7 and lane == 2:  # not already overlapping the ego
            x += 15.0
        neighbors.append(
            Neighbor(
                id=str(i),
                x=x,
                y=float(ROAD.lane_centre(lane)) + off,
                speed=v,
                scores=NeighborScores(s_tdbm=s, attention=(1.0, 0.5, 0.0, -0.5)),
            )
        )
    scene = three_lane_scene(*neighbors, speed=ego_speed)
    ev = evaluate(scene)
    for policy in ("tdbm", "autonovi"):
        b = ev.best[policy]
        if not ev.collision_free.any():
            continue  # nothing is safe; the planner then picks the latest collision
        if ev.rss_violated:
            # the RSS distance is violated now: the proper response is to brake (before any
            # margin; the safety-layer tests cover it), not a collision-free swerve
            assert ev.candidates.states.accel[b, 0] <= -PlannerConfig().safety.b_min + 1e-9
            continue
        assert ev.collision_free[b]
        st_ = ev.candidates.states
        for k in range(st_.x.shape[1]):  # brute force over steps and neighbours
            t = k * scene.dt
            for nb in neighbors:
                assert not _rect_overlap(
                    st_.x[b, k],
                    st_.y[b, k],
                    st_.psi[b, k],
                    4.8,
                    1.9,
                    nb.x + nb.speed * t,
                    nb.y,
                    4.8,
                    1.9,
                ), (policy, ev.best_id(policy), nb, t)


def test_car_inside_the_lateral_margin_does_not_switch_off_collision_checks() -> None:
    """A car beside, 0.2 m inside the lateral margin, makes every candidate violate a margin;
    the planner must still avoid the slow car ahead (bare-rectangle fallback), i.e. brake."""
    beside = Neighbor(id="b", x=0.0, y=5.55 + 2.1, speed=25.0, scores=CAREFUL)
    slow = Neighbor(id="s", x=16.0, y=5.55, speed=15.0, scores=CAREFUL)
    ev = evaluate(three_lane_scene(beside, slow))
    assert not ev.collision_free.any()
    best = ev.best_id("tdbm")
    assert best.startswith("keep/") and float(best.split("a=")[1]) <= -4.0
    st_ = ev.candidates.states
    b = ev.best["tdbm"]
    gap = (16.0 + 15.0 * np.arange(31) * 0.1) - st_.x[b] - 4.8
    assert gap.min() > 0  # never reaches the slow car
