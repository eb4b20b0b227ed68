"""``tdbm validate risee DIR --out OUT``: the behaviour model against real perceived-risk ratings.

Writes ``OUT/report.json``, ``OUT/predictions.csv``, ``OUT/validation.png`` and, for a look
at the groups, ``OUT/scenarios.csv`` (every scenario's features, rating and group) and
``OUT/same_vehicle_pairs.csv``. Details: docs/validation.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from app.commands.common import cli_errors

__all__ = ["commands", "risee"]

commands = typer.Typer()
validate = typer.Typer(help="External checks of the behaviour model on real ratings.")
commands.add_typer(validate, name="validate")


@validate.command("risee")
def risee(
    data: Annotated[
        Path, typer.Argument(help="The RISEE folder (trajectories/, map.xodr, ratings.csv).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Folder for the report and figures.")],
    scenarios: Annotated[
        str | None, typer.Option(help="A subset, e.g. 1-40,55 (default: all).")
    ] = None,
    n_splits: Annotated[int, typer.Option(help="Outer grouped folds.")] = 10,
    n_boot: Annotated[int, typer.Option(help="Group-bootstrap replicates.")] = 2000,
    seed: Annotated[int, typer.Option(help="Bootstrap seed.")] = 0,
    method: Annotated[
        str,
        typer.Option(
            help="Method of the paper and extended models: lasso_ols | ridge | "
            "elastic_net (the pre-registered primary model's is fixed)."
        ),
    ] = "lasso_ols",
) -> None:
    """Predict RISEE's perceived risk out of sample from trajectory features."""
    from app.services.validation import validate_risee_into

    with cli_errors():
        rep = validate_risee_into(
            data, out, scenarios=scenarios, n_splits=n_splits, n_boot=n_boot, seed=seed,
            method=method,
        )  # fmt: skip
    _print_report(rep)
    typer.echo(f"wrote {out}/report.json, predictions.csv, validation.png", err=True)


def _print_report(rep: dict[str, Any]) -> None:
    """Each model's out-of-fold r with its interval, and the two targets' verdicts (stderr)."""
    typer.echo(
        f"{rep['data']['n_scenarios']} scenarios in {rep['data']['n_groups']} groups; "
        "out-of-fold Pearson r [95 % CI]:",
        err=True,
    )
    for name, m in rep["models"].items():
        lo, hi = m["pearson_r_ci95"]
        typer.echo(f"  {name:<14} {m['pearson_r']:.3f} [{lo:.3f}, {hi:.3f}]", err=True)
    target = rep["target"]
    verdict = "met" if target["met"] else "NOT met"
    typer.echo(
        f"target (extended r >= {target['pearson_r']} and above both baselines): {verdict}",
        err=True,
    )
    prim = rep["primary_target"]
    typer.echo(
        f"primary model {prim['model']} (pre-registered): r = {prim['primary_r']:.3f}, "
        f"p_le_0 against dnda = {prim['p_le_0_vs_dnda']:.3f}; target (r >= "
        f"{prim['pearson_r']}, above dnda with p_le_0 <= {prim['max_p_le_0']}): "
        f"{'met' if prim['met'] else 'NOT met'}",
        err=True,
    )
