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
taken (and the file says so). ``tdbm-oracle`` uses ``tdbm-online``'s weights: the same cost
and model, only the scores' source differs.

The result is written as JSON (``analysis/navigation/data/tuned_weights.json``): the chosen
weights, every grid point's numbers, the training seeds, the grid, the episode settings, the
model and the date. The evaluation loads it with :func:`load_tuned`.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from itertools import product
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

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
    "SPEED_RATIO",
    "choose",
    "load_tuned",
    "tune",
]

#: The committed tuned weights.
DEFAULT_TUNED_PATH = Path(__file__).resolve().parents[1] / "data" / "tuned_weights.json"

#: Grids of the free weights, 4 × 5 = 20 points per policy: the same budget for each. A first
#: 3 × 3 grid (F 10/50/250, λ 1/3/6 m; w 6/12/24, d_t 10/15/25 m; the file
#: ``tuned_weights_3x3.json``) chose points on its edges for every policy (AutonoVi λ = 6 m,
#: blind d_t = 10 m, online w = 24 and d_t = 25 m), so each axis was extended past the edges
#: that bound, before any evaluation of the extended grid.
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


def _grid(policy: str) -> dict[str, tuple[float, ...]]:
    return GRIDS["autonovi" if policy == "autonovi" else "tdbm"]


def grid_points(policy: str) -> list[dict[str, float]]:
    """Every grid point of ``policy`` as {weight name: value}."""
    g = _grid(policy)
    names = list(g)
    return [dict(zip(names, vals, strict=True)) for vals in product(*(g[n] for n in names))]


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
    configs: list[EpisodeConfig] = []
    for sit in situations:
        for s in seeds:
            configs.append(replace(tpl, situation=sit, policy="base", seed=s))
    for p in policies:
        for point in grid_points(p):
            w = replace(PolicyWeights(), **point)
            for sit in situations:
                for s in seeds:
                    configs.append(replace(tpl, situation=sit, policy=p, seed=s, weights=w))
    rows = run_episodes(
        configs, fit=fit, workers=workers, out_csv=work_csv, progress=progress, scheduler=scheduler
    )
    base = rows[rows.policy == "base"]
    chosen: dict[str, Any] = {}
    for p in policies:
        weights, table, feasible = choose(rows[rows.policy == p], base, p)
        full = asdict(replace(PolicyWeights(), **weights))
        chosen[p] = {"weights": full, "meets_speed_constraint": feasible, "grid": table}
    if "tdbm-online" in chosen:
        chosen["tdbm-oracle"] = {
            "weights": chosen["tdbm-online"]["weights"],
            "from": "tdbm-online (same cost and model; only the scores' source differs)",
        }
    doc = {
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "training_seeds": [int(s) for s in seeds],
        "situations": list(situations),
        "sumo_release": releases_of(rows),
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
        "failed_episodes": list(rows.attrs.get("failures", [])),
    }
    out = Path(out_json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def load_tuned(path: str | Path = DEFAULT_TUNED_PATH) -> dict[str, PolicyWeights]:
    """{policy: weights} from a tuned-weights file; policies it lacks get the defaults.

    Raises
    ------
    ValueError
        If the file is not a tuned-weights file (naming the file and what is wrong).
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
        got = {name: PolicyWeights(**entry["weights"]) for name, entry in doc["policies"].items()}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{p}: not a tuned-weights file ({exc})") from None
    return {name: got.get(name, PolicyWeights()) for name in ("base", *POLICIES)}
