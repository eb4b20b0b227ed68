"""Fair tuning: the same grid search, with the same budget, of every policy's free weights.

Each tuned policy (:data:`.config.TUNED_POLICIES`) has two free weights and a 4 × 5 grid
(:data:`GRIDS`): AutonoVi its ``F`` and distance scale ``λ``; the TDBM cost its weight ``w`` and
near threshold ``d_t`` (``d_t2 = d_t + 20 m``). Every grid point runs on the same TRAINING
seeds and situations (disjoint from the held-out seeds of the evaluation). The chosen point
minimises

    objective = mean exposure_high_risk_s + 100 × mean collisions

over the training episodes, subject to the policy's mean speed being ≥ 95 % of ``base``'s (the
planner without any proximity cost) in *every* situation; ties go to the smaller weights.
If no point meets the speed constraint the point with the best worst-situation speed ratio is
taken (and the file says so). ``tdbm-oracle`` is tuned on its own, like every other policy: an
upper bound tuned with someone else's weights would understate what identification could give.

A chosen point on an edge of its grid is not tuned: the optimum may lie past it. So while a
policy's chosen point lies on an edge of an axis, that axis gets one more value past the edge
(the geometric step of the two values next to it: 1250 after 250 and 1250, 2 before 10 and 50)
and the new points run on the same seeds; at most :data:`MAX_EXTENSIONS` times per policy. The
file records each policy's final grid, its extensions and whether the choice is interior.

The result is written as JSON (``analysis/navigation/data/tuned_weights.json``): the chosen
weights, every grid point's numbers, the training seeds, the grid, the episode settings, the
model and the date. The evaluation loads it with :func:`load_tuned`.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, replace
from itertools import product
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.navigation.closed_loop.config import (
    POLICIES,
    TUNED_POLICIES,
    EpisodeConfig,
    PolicyWeights,
)
from analysis.navigation.closed_loop.runner import releases_of, run_episodes

if TYPE_CHECKING:
    from analysis.mapping import Fit

__all__ = [
    "COLLISION_PENALTY_S",
    "DEFAULT_TUNED_PATH",
    "GRIDS",
    "MAX_EXTENSIONS",
    "SPEED_RATIO",
    "choose",
    "edge_axis",
    "extend_axis",
    "load_tuned",
    "search",
    "tune",
]

#: The committed tuned weights.
DEFAULT_TUNED_PATH = Path(__file__).resolve().parents[1] / "data" / "tuned_weights.json"

#: Grids of the free weights, 4 × 5 = 20 points per policy: the same budget for each. A first
#: 3 × 3 grid (F 10/50/250, λ 1/3/6 m; w 6/12/24, d_t 10/15/25 m; its results in
#: docs/results/2026-12-15-closed-loop-3x3-grid.md) chose points on its edges for every policy
#: (AutonoVi λ = 6 m, blind d_t = 10 m, online w = 24 and d_t = 25 m), so each axis was extended
#: past the edges that bound, before any evaluation of the extended grid.
GRIDS: dict[str, dict[str, tuple[float, ...]]] = {
    "autonovi": {
        "f_vehicle": (10.0, 50.0, 250.0, 1250.0),
        "autonovi_scale_m": (1.0, 3.0, 6.0, 12.0, 24.0),
    },
    "tdbm": {"proximity": (6.0, 12.0, 24.0, 48.0), "d_t": (5.0, 10.0, 15.0, 25.0, 40.0)},
}

#: One collision costs as much as this much exposure [s].
COLLISION_PENALTY_S = 100.0
#: Least mean speed, relative to ``base``'s, in every situation.
SPEED_RATIO = 0.95
#: Most extensions of one policy's grid past its edges.
MAX_EXTENSIONS = 4


def _grid(policy: str) -> dict[str, tuple[float, ...]]:
    return GRIDS["autonovi" if policy == "autonovi" else "tdbm"]


def grid_points(
    policy: str, grid: Mapping[str, Sequence[float]] | None = None
) -> list[dict[str, float]]:
    """Every point of ``grid`` (default: ``policy``'s starting grid) as {weight name: value}."""
    g = _grid(policy) if grid is None else grid
    names = list(g)
    return [dict(zip(names, vals, strict=True)) for vals in product(*(g[n] for n in names))]


def edge_axis(
    weights: Mapping[str, float], grid: Mapping[str, Sequence[float]]
) -> tuple[str, str] | None:
    """The first axis whose lowest or highest value the chosen ``weights`` take, with the side
    (``"low"`` / ``"high"``), or None when the choice is interior on every axis."""
    for name, values in grid.items():
        if weights[name] == max(values):
            return name, "high"
        if weights[name] == min(values):
            return name, "low"
    return None


def extend_axis(values: Sequence[float], side: str) -> tuple[float, ...]:
    """``values`` with one more past ``side``: the geometric step of the two values next to it."""
    v = sorted(values)
    if side == "high":
        return (*v, v[-1] * v[-1] / v[-2])
    return (v[0] * v[0] / v[1], *v)


def choose(
    rows: pd.DataFrame, base: pd.DataFrame, policy: str
) -> tuple[dict[str, float], list[dict[str, Any]], bool]:
    """The chosen grid point of ``policy`` from its training rows and ``base``'s.

    Returns (weights, per-point table, whether the chosen point meets the speed constraint).
    """
    names = list(_grid(policy))
    base_speed = base.groupby("situation")["mean_speed_mps"].mean()
    table = []
    for key, g in rows.groupby(names, sort=True):
        vals = key if isinstance(key, tuple) else (key,)
        speed = g.groupby("situation")["mean_speed_mps"].mean()
        ratio = (speed / base_speed.reindex(speed.index)).to_numpy()
        objective = g["exposure_high_risk_s"].mean() + COLLISION_PENALTY_S * g["collisions"].mean()
        table.append(
            {
                **{n: float(v) for n, v in zip(names, vals, strict=True)},
                "objective": float(objective),
                "mean_exposure_high_risk_s": float(g["exposure_high_risk_s"].mean()),
                "mean_collisions": float(g["collisions"].mean()),
                "min_speed_ratio": float(np.min(ratio)),
                "episodes": int(len(g)),
            }
        )
    feasible = [r for r in table if r["min_speed_ratio"] >= SPEED_RATIO]
    if feasible:
        best = min(feasible, key=lambda r: (round(r["objective"], 9), *(r[n] for n in names)))
    else:
        best = max(table, key=lambda r: (r["min_speed_ratio"], *(-r[n] for n in names)))
    return {n: best[n] for n in names}, table, bool(feasible)


def search(
    policy: str,
    base: pd.DataFrame,
    run_points: Callable[[list[dict[str, float]]], pd.DataFrame],
) -> dict[str, Any]:
    """One policy's grid search, extended past the edges it chooses (module docstring).

    ``run_points(points)`` returns the training rows of those grid points (with every earlier
    point's, as a resumed :func:`run_episodes` does). Returns the policy's entry of the weights
    file, plus ``failures``: the episodes that failed.
    """
    grid = {n: tuple(v) for n, v in _grid(policy).items()}
    extensions: list[dict[str, Any]] = []
    while True:
        rows = run_points(grid_points(policy, grid))
        weights, table, feasible = choose(rows, base, policy)
        edge = edge_axis(weights, grid)
        if edge is None or len(extensions) >= MAX_EXTENSIONS:
            break
        grid[edge[0]] = extend_axis(grid[edge[0]], edge[1])
        extensions.append({"axis": edge[0], "side": edge[1], "values": list(grid[edge[0]])})
    return {
        "weights": asdict(replace(PolicyWeights(), **weights)),
        "meets_speed_constraint": feasible,
        "interior": edge is None,
        "search_grid": {n: list(v) for n, v in grid.items()},
        "extensions": extensions,
        "grid": table,
        "failures": list(rows.attrs.get("failures", [])),
    }


def tune(
    *,
    seeds: Sequence[int],
    situations: Sequence[str],
    fit: Fit,
    model: str,
    workers: int,
    work_csv: str | Path,
    out_json: str | Path,
    policies: Sequence[str] = TUNED_POLICIES,
    template: EpisodeConfig | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Run the grid search on the training ``seeds`` and write the chosen weights to
    ``out_json`` (every episode goes to ``work_csv``, resumable; ``workers`` processes, or Dask
    tasks with ``scheduler``, as :func:`run_episodes`)."""
    tpl = template or EpisodeConfig(situation="a", policy="base", seed=0)

    def episodes(policy: str, points: list[dict[str, float]]) -> list[EpisodeConfig]:
        return [
            replace(tpl, situation=sit, policy=policy, seed=s,
                    weights=replace(PolicyWeights(), **point))
            for point in points
            for sit in situations
            for s in seeds
        ]  # fmt: skip

    def run(configs: list[EpisodeConfig]) -> pd.DataFrame:
        return run_episodes(
            configs, fit=fit, workers=workers, out_csv=work_csv, progress=progress,
            scheduler=scheduler, model=model,
        )  # fmt: skip

    base = run(episodes("base", [{}]))
    failures = list(base.attrs.get("failures", []))
    chosen: dict[str, Any] = {}
    for p in policies:

        def run_points(points: list[dict[str, float]], policy: str = p) -> pd.DataFrame:
            return run(episodes(policy, points))

        chosen[p] = search(p, base, run_points)
        failures += chosen[p].pop("failures")
    doc = {
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "training_seeds": [int(s) for s in seeds],
        "situations": list(situations),
        "sumo_release": releases_of(base),
        "model": model,
        "objective": (
            f"mean exposure_high_risk_s + {COLLISION_PENALTY_S:g} x mean collisions over the "
            f"training episodes, subject to mean speed >= {SPEED_RATIO:g} x base's in every "
            "situation; ties -> smaller weights"
        ),
        "grids": {k: {n: list(v) for n, v in g.items()} for k, g in GRIDS.items()},
        "episode": {
            "duration_s": tpl.duration_s,
            "warmup_s": tpl.warmup_s,
            "preroll_s": tpl.preroll_s,
            "config_key": tpl.key(),
        },
        "base_mean_speed_mps": {
            str(k): float(v) for k, v in base.groupby("situation")["mean_speed_mps"].mean().items()
        },
        "policies": chosen,
        "failed_episodes": failures,
    }
    out = Path(out_json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def load_tuned(path: str | Path = DEFAULT_TUNED_PATH) -> dict[str, PolicyWeights]:
    """{policy: weights} from a tuned-weights file; policies it lacks get the defaults.

    Raises
    ------
    InputError
        If the file is not a tuned-weights file (naming the file and what is wrong).
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
        got = {name: PolicyWeights(**entry["weights"]) for name, entry in doc["policies"].items()}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{p}: not a tuned-weights file ({exc})") from None
    return {name: got.get(name, PolicyWeights()) for name in ("base", *POLICIES)}
