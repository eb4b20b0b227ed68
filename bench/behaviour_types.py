"""Benchmark: what the behaviour controller costs a SUMO run, and what the behaviour types do.

    .venv/bin/python bench/behaviour_types.py [--minutes 4] [--seed 3]

Runs the same freeway (3 lanes, 1,000 veh/h/lane) twice in libsumo: with the study mix, whose
surging, brake-checking and lane-switching drivers are commanded every step by
``analysis.simulation.behaviours.BehaviourController``, and with the default four-type mix (no
such drivers: the controller has nothing to do), and prints the wall time of each; then the
median extended features per driver type of the study-mix run (the table of
docs/sample_traffic.md, "Behaviour types"). The load average is printed: other jobs on the
machine slow every figure.
"""

from __future__ import annotations

import argparse
import os
import time

from analysis.features import compute_features
from analysis.simulation import FreewayLayout, simulate_traffic
from analysis.simulation.drivers import DEFAULT_MIX, STUDY_MIX

COLUMNS = ["thw_min", "hard_brake_rate", "lane_change_rate", "acc_long_std", "ttc_min"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=4.0)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    runs = {}
    for name, mix in (("study mix", STUDY_MIX), ("default mix", DEFAULT_MIX)):
        t0 = time.perf_counter()
        runs[name] = simulate_traffic(
            minutes=args.minutes, layout=FreewayLayout(lanes=3), demand_vphpl=1000.0,
            mix=dict(mix), seed=args.seed,
        )  # fmt: skip
        wall = time.perf_counter() - t0
        print(f"{name}: {wall:.2f} s wall for {60 * args.minutes + 60:.0f} s simulated, "
              f"{runs[name].tracks.n_vehicles} vehicles recorded")  # fmt: skip
    study = runs["study mix"]
    table = compute_features(study.tracks, feature_set="extended").merge(
        study.vehicles[["vehicle_id", "driver_type"]], on="vehicle_id"
    )
    medians = table.groupby("driver_type")[COLUMNS].median().round(2)
    medians["n"] = table.groupby("driver_type").size()
    print(medians.to_string())
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
