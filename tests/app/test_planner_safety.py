"""The safety layer over HTTP: boxed-in scenes stop short in the lane, the answer names
overrides and emergencies, and a braking neighbour (given or observed) is foreseen."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

URL = "/api/v1/planner/evaluate"
NEUTRAL = {"s_tdbm": 0.0, "following": 0.0, "preceding": 0.0, "adjacent": 0.0, "far": 0.0}
LENGTH = 4.8

#: (ego speed [m/s], offset from the lane centre [m], bumper gap to the stopped car [m]): the
#: scenes in which the planner without the safety layer chose keep/a=-2.0 (needs 6.25 m),
#: right/T=3.0/a=+1.0 (into the car alongside), keep/a=-4.0 (needs 9.0 m) and keep/a=-6.0
#: (needs 12 m), and three more of the kind.
BOXED_IN = [(5.0, 0.3, 6.0), (5.0, 0.0, 2.2), (8.5, 0.0, 5.5), (12.0, 0.0, 10.0),
            (15.0, 0.1, 16.0), (5.0, 0.1, 3.0), (8.5, 0.3, 7.0)]  # fmt: skip


def boxed_in(speed: float, offset: float, gap: float) -> dict[str, Any]:
    """Middle of three lanes, cars alongside in both neighbouring lanes at the ego's speed, a
    stopped car ahead in the ego's lane."""
    alongside = [
        {"id": side, "x": 0.0, "y": y, "speed": speed, "scores": NEUTRAL}
        for side, y in (("left", 1.85), ("right", 9.25))
    ]
    stopped = {"id": "stopped", "x": gap + LENGTH, "y": 5.55, "speed": 0.0, "scores": NEUTRAL}
    return {
        "road": {"lanes": 3, "lane_width": 3.7},
        "ego": {"x": 0.0, "y": 5.55 + offset, "speed": speed, "lane": 2,
                "desired_speed": speed + 3.0},
        "neighbors": [*alongside, stopped],
        "cost": "both",
    }  # fmt: skip


@pytest.mark.parametrize(("speed", "offset", "gap"), BOXED_IN)
def test_boxed_in_the_chosen_candidate_keeps_the_lane_and_stops_short(
    client, speed: float, offset: float, gap: float
) -> None:  # type: ignore[no-untyped-def]
    r = client.post(URL, json=boxed_in(speed, offset, gap))
    assert r.status_code == 200, r.text
    out = r.json()
    by_id = {c["id"]: c for c in out["candidates"]}
    stopped_rear = gap + LENGTH - LENGTH / 2
    for policy in ("tdbm", "autonovi"):
        best = by_id[out["best"][policy]]
        assert best["id"].startswith("keep/"), (policy, best["id"])
        assert best["end_lane"] == 2
        # the horizon (3 s) is longer than any stop from ≤ 15 m/s: the end is where it stops
        assert best["end_x"] + LENGTH / 2 < stopped_rear, (policy, best["id"])
        assert set(out["safety"][policy]) == {"overridden", "reason", "cost_choice"}
    assert isinstance(out["emergency"], bool)


def test_answer_names_an_override_and_the_emergency(client) -> None:  # type: ignore[no-untyped-def]
    """12 m/s, 10 m from a stopped car: even the emergency stop comes within the 1 m margin,
    so no candidate is safe and the fallback takes over."""
    out = client.post(URL, json=boxed_in(12.0, 0.0, 10.0)).json()
    assert out["emergency"] is True
    assert out["rss_violated"] == ["stopped"]
    for policy in ("tdbm", "autonovi"):
        assert out["safety"][policy]["reason"] == "no_safe_candidate"
        assert out["best"][policy] == "keep/a=-8.0"
    calm = client.post(URL, json=boxed_in(12.0, 0.0, 80.0)).json()
    assert calm["emergency"] is False and calm["rss_violated"] == []
    assert all(not s["overridden"] and s["reason"] is None for s in calm["safety"].values())
    assert all(isinstance(c["rss_safe"], bool) for c in calm["candidates"])


def _leader(**extra: Any) -> dict[str, Any]:
    return {
        "road": {"lanes": 1, "lane_width": 3.7},
        "ego": {"x": 0.0, "y": 1.85, "speed": 25.0, "lane": 1},
        "neighbors": [{"id": "lead", "x": 25.0 + LENGTH, "y": 1.85, "speed": 25.0,
                       "scores": NEUTRAL, **extra}],
        "cost": "both",
    }  # fmt: skip


def test_a_braking_leader_is_foreseen_given_or_observed(client) -> None:  # type: ignore[no-untyped-def]
    """A leader 25 m ahead at the ego's speed: at constant velocity the ego holds its speed;
    braking at 6 m/s² (given as ``accel``, or observed over the last 0.5 s of its history)
    the ego brakes now."""
    steady = client.post(URL, json=_leader()).json()
    assert steady["best"]["autonovi"] == "keep/a=+0.0"
    t = np.round(np.arange(0.0, 1.01, 0.1), 2)
    v = 25.0 + 6.0 * (1.0 - t)  # braking at 6 m/s², at 25 m/s now
    x = 25.0 + LENGTH + LENGTH / 2 - np.cumsum(v[::-1])[::-1] * 0.1 + v[-1] * 0.1
    history = np.column_stack([t - 1.0, x, np.full_like(t, 1.85), v]).tolist()
    for extra in ({"accel": -6.0}, {"history": history}):
        out = client.post(URL, json=_leader(**extra)).json()
        for policy in ("tdbm", "autonovi"):
            assert float(out["best"][policy].split("a=")[1]) <= -2.0, (extra.keys(), out["best"])
