"""Exploratory: what the transforms and the method each contribute on RISEE, same folds.

    .venv/bin/python bench/risee_ablation.py DIR/scenarios.csv

``DIR`` is the ``--out`` folder of a ``tdbm validate risee`` run (its ``scenarios.csv`` has
every scenario's features, rating, raters and group). For the paper set, the extended set and
the extended set without the five 2-D and follower measures (its 23 earlier keys), both
vehicles, it prints the out-of-fold Pearson r of Lasso + OLS and of ridge, each with linear
scaling and with the declared transforms (:func:`analysis.validation.cv.lasso_ols_oof`, the
10 grouped folds of the validation, weights by raters). Then, for the ego's ``ttc_min`` and
``thw_min``, how far two steps of the raw value move on the scaled axis, linear and inverse.

These figures come after the pre-registered run and were not used to choose it: they are
exploratory (docs/validation.md). RISEE: Wu et al., ITSC 2025, CC BY 4.0.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import pandas as pd

from analysis.mapping.scaling import apply_scaling, percentile_scaling
from analysis.validation.cv import lasso_ols_oof, metrics, outer_folds
from analysis.validation.risee import _columns

NEW_KEYS = ("ttc2d_min", "tet2d3", "act_min", "drac_max", "brake_follower_rate")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios_csv")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    t = pd.read_csv(args.scenarios_csv).set_index("scenario")
    y = t["sub_avg"].to_numpy(float)
    w = t["n_raters"].to_numpy(float)
    g = t["group"].to_numpy()
    folds = outer_folds(g, 10)
    earlier = [c for c in _columns("extended") if not c.endswith(NEW_KEYS)]
    sets = {
        "paper": _columns("paper"),
        "extended": _columns("extended"),
        "extended, 23 earlier keys": earlier,
    }
    for name, cols in sets.items():
        for method in ("lasso_ols", "ridge"):
            for transformed in (False, True):
                pred, _ = lasso_ols_oof(
                    t[cols], y, w, g, folds, method=method, transformed=transformed
                )
                label = "declared" if transformed else "linear"
                r = metrics(y, pred)["pearson_r"]
                print(f"{name:<27}{method:<11}{label:<10}r = {r:.3f}")
    steps = {"ttc_min": [(3.0, 1.0), (10.0, 20.0)], "thw_min": [(1.0, 0.5), (5.0, 10.0)]}
    for key, pairs in steps.items():
        col = t[[f"ego_{key}"]].to_numpy(float)
        for transform in ("linear", "inverse"):
            s = percentile_scaling(col, [key], transforms={key: transform})
            moves = [
                abs(float(np.diff(apply_scaling(np.array([[a], [b]]), [key], s)[:, 0])[0]))
                for a, b in pairs
            ]
            print(
                f"ego {key} {transform:<8} p5 {s[key].p5:.3f} p95 {s[key].p95:.3f}; "
                + ", ".join(
                    f"{a:g} -> {b:g} s moves {m:.2f}"
                    for (a, b), m in zip(pairs, moves, strict=True)
                )
            )


if __name__ == "__main__":
    main()
