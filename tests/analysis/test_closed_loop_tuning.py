"""The tuning's choice rule on hand-made training rows, and the weights file (no SUMO)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.navigation.closed_loop import (
    TUNED_POLICIES,
    EpisodeConfig,
    PolicyWeights,
    planner_config,
)
from analysis.navigation.closed_loop.tuning import (
    GRIDS,
    choose,
    edge_axis,
    extend_axis,
    grid_points,
    load_tuned,
    search,
)


def _rows(points: dict[tuple[float, float], tuple[float, float]]) -> pd.DataFrame:
    """Two situations; per (F, scale): (exposure, speed) in both."""
    out = []
    for (f, lam), (e, v) in points.items():
        for sit in ("a", "b"):
            out.append(
                {"situation": sit, "f_vehicle": f, "autonovi_scale_m": lam,
                 "exposure_high_risk_s": e, "collisions": 0.0, "mean_speed_mps": v}
            )  # fmt: skip
    return pd.DataFrame(out)


def test_same_budget_for_every_policy() -> None:
    assert len(grid_points("autonovi")) == len(grid_points("tdbm-online")) == 20
    assert grid_points("tdbm-blind") == grid_points("tdbm-online")
    assert {tuple(g) for g in GRIDS.values()} == {("f_vehicle", "autonovi_scale_m"),
                                                  ("proximity", "d_t")}  # fmt: skip


def test_choice_minimises_exposure_under_the_speed_constraint() -> None:
    base = pd.DataFrame({"situation": ["a", "b"], "mean_speed_mps": [28.0, 28.0]})
    rows = _rows({
        (10.0, 1.0): (20.0, 28.0),
        (50.0, 3.0): (5.0, 27.0),    # 96 % of base: allowed
        (250.0, 6.0): (1.0, 25.0),   # 89 %: too slow, although least exposed
        (250.0, 1.0): (5.0, 27.5),   # ties with (50, 3): the smaller F wins
    })  # fmt: skip
    w, table, feasible = choose(rows, base, "autonovi")
    assert feasible and w == {"f_vehicle": 50.0, "autonovi_scale_m": 3.0}
    slow = next(r for r in table if r["f_vehicle"] == 250.0 and r["autonovi_scale_m"] == 6.0)
    assert slow["min_speed_ratio"] == pytest.approx(25 / 28)
    # a collision costs 100 s of exposure
    rows.loc[(rows.f_vehicle == 50.0), "collisions"] = 1.0
    w, _, _ = choose(rows, base, "autonovi")
    assert w == {"f_vehicle": 250.0, "autonovi_scale_m": 1.0}
    # nothing fast enough: the best worst-situation speed ratio is taken, and flagged
    w, _, feasible = choose(rows[rows.f_vehicle == 250.0].assign(mean_speed_mps=20.0), base,
                            "autonovi")  # fmt: skip
    assert not feasible and w == {"f_vehicle": 250.0, "autonovi_scale_m": 1.0}


def test_weights_file_round_trip_and_planner_settings(tmp_path: Path) -> None:
    doc = {"training_seeds": [0, 1], "created": "x", "model": "m", "policies": {
        "autonovi": {"weights": {"f_vehicle": 250.0, "autonovi_scale_m": 6.0, "proximity": 12.0,
                                 "d_t": 15.0, "d_t2_extra_m": 20.0}},
        "tdbm-online": {"weights": {"f_vehicle": 50.0, "autonovi_scale_m": 1.0, "proximity": 24.0,
                                    "d_t": 25.0, "d_t2_extra_m": 20.0}},
    }}  # fmt: skip
    p = tmp_path / "w.json"
    p.write_text(json.dumps(doc))
    got = load_tuned(p)
    assert got["autonovi"].autonovi_scale_m == 6.0 and got["tdbm-blind"] == PolicyWeights()
    cfg = EpisodeConfig(situation="a", policy="tdbm-online", seed=0, weights=got["tdbm-online"])
    pc = planner_config(cfg)
    assert (pc.weights.proximity, pc.proximity.d_t, pc.proximity.d_t2) == (24.0, 25.0, 45.0)
    base = planner_config(EpisodeConfig(situation="a", policy="base", seed=0))
    assert base.weights.f_vehicle == 0.0  # no proximity cost at all
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a tuned-weights file"):
        load_tuned(tmp_path / "bad.json")


def test_an_edge_choice_extends_its_axis_by_the_geometric_step() -> None:
    grid = {"f_vehicle": (10.0, 50.0, 250.0, 1250.0), "autonovi_scale_m": (1.0, 3.0, 6.0)}
    assert edge_axis({"f_vehicle": 250.0, "autonovi_scale_m": 3.0}, grid) is None
    assert edge_axis({"f_vehicle": 1250.0, "autonovi_scale_m": 3.0}, grid) == ("f_vehicle", "high")
    assert edge_axis({"f_vehicle": 50.0, "autonovi_scale_m": 1.0}, grid) == (
        "autonovi_scale_m", "low",
    )  # fmt: skip
    assert extend_axis(grid["f_vehicle"], "high") == (10.0, 50.0, 250.0, 1250.0, 6250.0)
    assert extend_axis(grid["f_vehicle"], "low") == (2.0, 10.0, 50.0, 250.0, 1250.0)


def test_the_search_extends_until_its_choice_is_interior() -> None:
    # exposure is least at F = 6250 and scale 6 m (an analytic bowl in log F): the starting
    # grid's best F, 1250, is its edge, so the axis grows to 6250 and then 31250, where 6250
    # is interior; the scale's best, 6, is interior from the start
    base = pd.DataFrame({"situation": ["a", "b"], "mean_speed_mps": [28.0, 28.0]})
    ran: list[list[dict[str, float]]] = []

    def run_points(points: list[dict[str, float]]) -> pd.DataFrame:
        ran.append(points)
        bowl = {
            (p["f_vehicle"], p["autonovi_scale_m"]): (
                (np.log(p["f_vehicle"] / 6250.0)) ** 2 + (np.log(p["autonovi_scale_m"] / 6.0)) ** 2,
                28.0,
            )
            for p in points
        }
        return _rows(bowl)

    entry = search("autonovi", base, run_points)
    assert entry["weights"]["f_vehicle"] == 6250.0
    assert entry["weights"]["autonovi_scale_m"] == 6.0
    assert entry["interior"] is True
    assert [e["axis"] for e in entry["extensions"]] == ["f_vehicle", "f_vehicle"]
    assert entry["search_grid"]["f_vehicle"][-2:] == [6250.0, 31250.0]
    assert len(ran) == 3


def test_every_policy_is_tuned_the_oracle_on_its_own() -> None:
    assert set(TUNED_POLICIES) == {"autonovi", "tdbm-blind", "tdbm-online", "tdbm-oracle"}
