"""``POST /api/v1/planner/evaluate``: the §10 payloads, batches, models, limits, bad input."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, FEATURE_KEYS
from analysis.mapping import paper_2018, predict
from app.models import FitRow

URL = "/api/v1/planner/evaluate"
AGGRESSIVE = {"s_tdbm": -5.0, "following": 1.5, "preceding": 1.5, "adjacent": 1.5, "far": 0.5}
CAREFUL = {"s_tdbm": 4.0, "following": -1.0, "preceding": -1.0, "adjacent": -1.0, "far": -1.5}


def scene(**over: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "road": {"lanes": 3, "lane_width": 3.7},
        "ego": {"x": 0, "y": 5.55, "speed": 25, "heading": 0, "lane": 2},
        "neighbors": [
            {"id": "7", "x": 12, "y": 5.55, "speed": 25, "lane": 2, "scores": AGGRESSIVE}
        ],
        "model": "paper-2018",
        "cost": "both",
        "horizon_s": 3.0,
        "candidates": None,
    }
    body.update(over)
    return body


def test_scene_answers_the_section_10_shape(client) -> None:  # type: ignore[no-untyped-def]
    r = client.post(URL, json=scene())
    assert r.status_code == 200, r.text
    out = r.json()
    assert set(out) >= {"neighbors", "candidates", "best"}
    (nb,) = out["neighbors"]
    assert nb["id"] == "7" and nb["s_tdbm"] == -5.0
    assert nb["attention"] == {k: AGGRESSIVE[k] for k in ATTENTION_KEYS}
    assert nb["risk"] == pytest.approx(1 / (1 + np.exp(-5.0)))  # ρ = 1 / (1 + exp(S / 1))
    c = out["candidates"][0]
    assert set(c) >= {"id", "end_lane", "end_x", "end_y", "collision_free", "total_cost", "terms"}
    assert set(c["terms"]) == {"proximity", "lane_change", "route", "smoothness", "speed"}
    assert set(c["total_cost"]) == {"tdbm", "autonovi"}
    ids = [c["id"] for c in out["candidates"]]
    assert out["best"]["autonovi"].startswith("keep/")
    assert out["best"]["tdbm"].split("/")[0] in {"left", "right"}  # the aggressive car ahead
    assert out["best"]["tdbm"] in ids
    for c in out["candidates"]:  # totals are the sum of their terms
        t = c["terms"]
        base = t["lane_change"] + t["route"] + t["smoothness"] + t["speed"]
        for p in ("tdbm", "autonovi"):
            assert c["total_cost"][p] == pytest.approx(base + t["proximity"][p])


def test_single_cost_gives_numbers_and_only_that_best(client) -> None:  # type: ignore[no-untyped-def]
    out = client.post(
        URL, json=scene(cost="autonovi", neighbors=[{"id": 3, "x": 30, "y": 1.85, "speed": 20}])
    ).json()
    assert set(out["best"]) == {"autonovi"}
    assert isinstance(out["candidates"][0]["total_cost"], float)
    assert out["neighbors"][0] == {
        "id": "3",
        "s_tdbm": None,
        "risk": None,
        "attention": dict.fromkeys(ATTENTION_KEYS),
        "imputed_features": None,
    }


def test_batch_returns_results_in_order(client) -> None:  # type: ignore[no-untyped-def]
    careful = scene(neighbors=[{"id": "7", "x": 12, "y": 5.55, "speed": 25, "scores": CAREFUL}])
    r = client.post(URL, json={"scenes": [scene(), careful]})
    assert r.status_code == 200, r.text
    res = r.json()["results"]
    assert len(res) == 2
    assert res[0]["best"]["tdbm"].startswith(("left", "right"))
    assert res[1]["best"]["tdbm"].startswith("keep")


def test_client_candidates_are_rolled_out(client) -> None:  # type: ignore[no-untyped-def]
    cands = [
        {"id": "straight", "steer": [0.0] * 30, "accel": [0.0] * 30},
        {"id": "brake", "steer": [0.0] * 30, "accel": [-2.0] * 30},
    ]
    out = client.post(URL, json=scene(candidates=cands, neighbors=[])).json()
    by = {c["id"]: c for c in out["candidates"]}
    assert by["straight"]["end_x"] == pytest.approx(25 * 3.0)
    # explicit Euler: x = Σ v_k dt with v_k = 25 - 2 k dt
    assert by["brake"]["end_x"] == pytest.approx(sum((25 - 0.2 * k) * 0.1 for k in range(30)))
    assert out["best"] == {"tdbm": "straight", "autonovi": "straight"}


def test_features_give_the_mapping_scores(client) -> None:  # type: ignore[no-untyped-def]
    feats = {"s_center": 3.0, "v_nei": 40.0, "s_front": 20.0, "v_avg": 28.0, "j_l": 0.5}
    body = scene(neighbors=[{"id": "f", "x": 40, "y": 9.25, "speed": 28, "features": feats}])
    out = client.post(URL, json=body).json()
    want = predict(paper_2018(), {k: feats.get(k) for k in FEATURE_KEYS})
    nb = out["neighbors"][0]
    assert nb["s_tdbm"] == pytest.approx(float(want.s_tdbm[0]))
    for k in ATTENTION_KEYS:
        assert nb["attention"][k] == pytest.approx(float(want.attention[k].iloc[0]))


def test_latest_and_fit_id_models_come_from_the_fits_table(client, db_session: Session) -> None:  # type: ignore[no-untyped-def]
    feats = {"s_center": 1.0, "v_nei": 10.0, "s_front": 20.0, "v_avg": 25.0, "j_l": 0.3}
    body = scene(neighbors=[{"id": "f", "x": 40, "y": 9.25, "speed": 28, "features": feats}])
    r = client.post(URL, json={**body, "model": "latest"})
    assert r.status_code == 404 and "no fit" in r.json()["detail"]
    payload = paper_2018().to_dict()
    payload["s_tdbm"]["coefficients"][-1] += 10.0  # a distinguishable fit: S shifted by +10
    row = FitRow(n_responses=1, n_participants=1, n_clips=1, params={}, result=payload)
    db_session.add(row)
    db_session.commit()
    base = client.post(URL, json=body).json()["neighbors"][0]["s_tdbm"]
    for model in ("latest", row.id, str(row.id)):
        got = client.post(URL, json={**body, "model": model}).json()["neighbors"][0]["s_tdbm"]
        assert got == pytest.approx(base + 10.0)
    r = client.post(URL, json={**body, "model": row.id + 1})
    assert r.status_code == 404


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (
            {
                "neighbors": [
                    {"id": str(i), "x": 50 + 10 * i, "y": 1.85, "speed": 20} for i in range(201)
                ]
            },
            "neighbors",
        ),
        (
            {"candidates": [{"id": i, "steer": [0] * 30, "accel": [0] * 30} for i in range(2001)]},
            "candidates",
        ),
        (
            {
                "neighbors": [
                    {
                        "id": "h",
                        "x": 9,
                        "y": 1.85,
                        "speed": 20,
                        "history": [[0.1 * i, i, 1.85, 20] for i in range(601)],
                    }
                ]
            },
            "neighbors.0.history",
        ),
        ({"ego": {"x": 0, "y": 50, "speed": 25}}, ""),  # off the road
        ({"ego": {"x": 0, "y": 5.55, "speed": -1}}, "ego.speed"),
        ({"cost": "fastest"}, "cost"),
        ({"horizon_s": 60}, "horizon_s"),
        ({"road": {"lanes": 0}}, "road.lanes"),
        ({"candidates": [{"id": "c", "steer": [0] * 5, "accel": [0] * 5}]}, ""),
        (
            {"neighbors": [{"id": "x", "x": 9, "y": 1.85, "speed": 20, "features": {"v_fast": 1}}]},
            "neighbors.0.features",
        ),
    ],
)
def test_bad_or_oversized_input_is_422_naming_the_field(client, change, field) -> None:  # type: ignore[no-untyped-def]
    r = client.post(URL, json=scene(**change))
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(d["field"].startswith(field) for d in detail), detail


def test_tdbm_without_scores_is_422_naming_the_neighbour(client) -> None:  # type: ignore[no-untyped-def]
    r = client.post(URL, json=scene(neighbors=[{"id": "n9", "x": 20, "y": 5.55, "speed": 20}]))
    assert r.status_code == 422
    (entry,) = r.json()["detail"]
    assert "n9" in entry["msg"] and "scores" in entry["msg"]


def test_too_much_work_is_413(client) -> None:  # type: ignore[no-untyped-def]
    big = scene(
        neighbors=[{"id": str(i), "x": 10.0 * i, "y": 1.85, "speed": 20} for i in range(200)],
        candidates=[{"id": i, "steer": [0] * 100, "accel": [0] * 100} for i in range(2000)],
        horizon_s=10.0,
        cost="autonovi",
    )
    r = client.post(URL, json=big)
    assert r.status_code == 413 and "limit" in r.json()["detail"]


def test_non_object_and_broken_json_are_4xx(client) -> None:  # type: ignore[no-untyped-def]
    assert client.post(URL, json=[1, 2]).status_code == 422
    r = client.post(URL, content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=20,
)


def mutate(base: dict[str, Any], path: list[str], value: Any) -> dict[str, Any]:
    out = json.loads(json.dumps(base))
    node = out
    for p in path[:-1]:
        node = node[p] if isinstance(node, dict) else node[0]
    if isinstance(node, dict):
        node[path[-1]] = value
    return out


PATHS = [
    ["road"],
    ["road", "lanes"],
    ["road", "lane_width"],
    ["ego"],
    ["ego", "y"],
    ["ego", "speed"],
    ["ego", "lane"],
    ["neighbors"],
    ["model"],
    ["cost"],
    ["horizon_s"],
    ["candidates"],
    ["scenes"],
    ["dt"],
]


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(st.sampled_from(PATHS), json_values, json_values)
def test_random_json_never_gives_a_500(client, path, value, whole) -> None:  # type: ignore[no-untyped-def]
    for body in (mutate(scene(), path, value), whole):
        r = client.post(URL, json=body)
        assert r.status_code in (200, 404, 413, 422), (body, r.status_code, r.text)
        assert "detail" in r.json() or r.status_code == 200


def test_deeply_nested_json_is_422_not_500(client) -> None:  # type: ignore[no-untyped-def]
    body = b"[" * 100_000 + b"]" * 100_000
    r = client.post(URL, content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_history_gives_the_trajectory_core_scores(client) -> None:  # type: ignore[no-untyped-def]
    from analysis.navigation.scores import scores_from_histories

    t = np.arange(0.0, 10.0, 0.1)
    weave = np.c_[t, 25 * t - 230, 5.55 + 1.2 * np.sin(2 * np.pi * t / 4), np.full_like(t, 25.0)]
    body = scene(
        neighbors=[{"id": "w", "x": 20, "y": 5.55, "speed": 25, "history": weave.tolist()}]
    )
    r = client.post(URL, json=body)
    assert r.status_code == 200, r.text
    (want,) = scores_from_histories(paper_2018(), [weave], lane_width=3.7, lanes=3)
    assert r.json()["neighbors"][0]["s_tdbm"] == pytest.approx(want.s_tdbm)


def test_straight_single_history_is_scored_not_an_error(client) -> None:  # type: ignore[no-untyped-def]
    """One neighbour alone that never moves sideways: the answer is 200 with finite scores,
    and names what the mapping's missing-value rule filled (no leader: s_front)."""
    t = np.arange(0.0, 5.0, 0.1)
    hist = np.c_[t, 25 * t - 100, np.full_like(t, 5.55), np.full_like(t, 25.0)].tolist()
    body = scene(neighbors=[{"id": "s", "x": 25, "y": 5.55, "speed": 25, "history": hist}])
    r = client.post(URL, json=body)
    assert r.status_code == 200, r.text
    (nb,) = r.json()["neighbors"]
    assert np.isfinite(nb["s_tdbm"])
    assert nb["imputed_features"] == ["s_front"]


def test_imputed_features_are_named_per_neighbour(client) -> None:  # type: ignore[no-untyped-def]
    measured = {"s_center": 2.0, "v_nei": 30.0, "s_front": 15.0, "v_avg": 27.0, "j_l": 0.4}
    partial = {"v_nei": 30.0, "s_front": 15.0, "v_avg": 27.0}  # no lateral data
    body = scene(
        neighbors=[
            {"id": "a", "x": 20, "y": 5.55, "speed": 25, "features": measured},
            {"id": "b", "x": -20, "y": 5.55, "speed": 25, "features": partial},
            {"id": "c", "x": 40, "y": 1.85, "speed": 25, "scores": CAREFUL},
        ]
    )
    r = client.post(URL, json=body)
    assert r.status_code == 200, r.text
    got = {nb["id"]: nb["imputed_features"] for nb in r.json()["neighbors"]}
    assert got == {"a": [], "b": ["j_l", "s_center"], "c": []}
    assert r.json()["feature_set"] == "paper"  # paper-2018 scored a and b
    only_scores = client.post(URL, json=scene()).json()
    assert only_scores["feature_set"] is None  # no model was needed


def test_endpoint_and_closed_loop_give_the_same_scores(client) -> None:  # type: ignore[no-untyped-def]
    """One scoring path: the same histories through POST /planner/evaluate and through the
    closed loop's scoring call give the same S, and the ego's history makes it the leader of
    the car tailgating it."""
    from analysis.navigation.closed_loop import online_scores

    t = np.round(np.arange(0.0, 8.0, 0.1), 10)
    ego = np.c_[t, 100 + 27 * t, np.full_like(t, 5.55), np.full_like(t, 27.0)]
    tailgater = np.c_[t, 93 + 27 * t, np.full_like(t, 5.55), np.full_like(t, 27.0)]  # 2.2 m gap
    weaver = np.c_[t, 130 + 25 * t, 1.85 + 0.8 * np.sin(2 * np.pi * t / 4), np.full_like(t, 25.0)]
    hist = {"ego": ego.tolist(), "tail": tailgater.tolist(), "weave": weaver.tolist()}
    sizes = {"ego": (4.8, 1.9), "tail": (4.5, 1.8), "weave": (5.0, 2.0)}
    loop = online_scores(
        paper_2018(), hist, sizes, ["tail", "weave"], lane_width=3.7, lanes=3, window_s=15.0
    )
    body = scene(
        ego={"x": 100 + 27 * 7.9 - 2.4, "y": 5.55, "speed": 27, "lane": 2, "length": 4.8,
             "width": 1.9, "history": hist["ego"]},
        neighbors=[
            {"id": v, "x": hist[v][-1][1] - sizes[v][0] / 2, "y": hist[v][-1][2], "speed": 25,
             "length": sizes[v][0], "width": sizes[v][1], "history": hist[v]}
            for v in ("tail", "weave")
        ],
    )  # fmt: skip
    r = client.post(URL, json=body)
    assert r.status_code == 200, r.text
    got = {nb["id"]: nb for nb in r.json()["neighbors"]}
    for v in ("tail", "weave"):
        assert got[v]["s_tdbm"] == pytest.approx(loop[v].s_tdbm, rel=1e-12, abs=1e-12)
        for j, k in enumerate(ATTENTION_KEYS):
            assert got[v]["attention"][k] == pytest.approx(loop[v].attention[j], rel=1e-12)
    # The ego leads the tailgater, so its gap is measured, not imputed.
    assert "s_front" not in got["tail"]["imputed_features"]
    without_ego = dict(body, ego={k: v for k, v in body["ego"].items() if k != "history"})
    alone = {nb["id"]: nb for nb in client.post(URL, json=without_ego).json()["neighbors"]}
    assert "s_front" in alone["tail"]["imputed_features"]
    assert alone["tail"]["s_tdbm"] != pytest.approx(got["tail"]["s_tdbm"])


num = st.one_of(st.floats(0, 30), st.floats(-1e4, 1e4, allow_nan=False), st.integers(-1000, 1000))
history_rows = st.lists(st.tuples(num, num, num, num), min_size=0, max_size=12)
neighbor_json = st.fixed_dictionaries(
    {"id": st.text(max_size=4), "x": num, "y": num, "speed": num},
    optional={
        "history": history_rows,
        "features": st.dictionaries(st.sampled_from(FEATURE_KEYS), st.none() | num, max_size=4),
        "scores": st.fixed_dictionaries(
            {k: num for k in ("s_tdbm", "following", "preceding", "adjacent", "far")}
        ),
        "heading": num,
    },
)


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    st.lists(neighbor_json, max_size=4),
    st.sampled_from(["tdbm", "autonovi", "both"]),
    st.floats(0.05, 12),
    num,
    num,
)
def test_random_scenes_never_give_a_500(client, neighbors, cost, horizon, ego_y, ego_speed) -> None:  # type: ignore[no-untyped-def]
    body = scene(
        neighbors=neighbors,
        cost=cost,
        horizon_s=horizon,
        ego={"x": 0, "y": ego_y, "speed": ego_speed},
    )
    r = client.post(URL, json=body)
    assert r.status_code in (200, 404, 413, 422), (body, r.status_code, r.text)
