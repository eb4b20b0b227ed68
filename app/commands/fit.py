"""``tdbm fit``: refit the TDBM mapping offline, from the database or from exported files.

From the database (``TDBM_DATABASE_URL``, the embedded SQLite file by default) it does what
``POST /api/v1/fits`` does: fit every stored response, store the fit with its figures (unless
``--no-store``). From files (``--responses responses.csv --manifest DIR/manifest.json``) it
fits a ``GET /api/v1/responses?format=csv`` export against the clips' features in a renderer
manifest, touching no database.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from analysis.keys import DEFAULT_FEATURE_SET, FEATURE_SETS
from app.commands.common import cli_errors, fail

__all__ = ["commands", "fit", "score", "summary"]

commands = typer.Typer()


def summary(payload: dict[str, Any]) -> str:
    """Plain-text tables of a fit: coefficients, cross-validated errors, PCA, reliability."""

    def row(name: str, values: list[float | None]) -> str:
        return f"  {name:<12}" + "".join(
            f"{'-' if v is None else format(v, '.3f'):>10}" for v in values
        )

    lines = [
        f"fit {payload.get('id') or '(not stored)'}: {payload['n_responses']} responses, "
        f"{payload['n_participants']} participants, {payload['n_clips']} clips, feature set "
        f"{payload.get('feature_set', DEFAULT_FEATURE_SET)}"
    ]
    for part in ("behavior", "attention"):
        feats = payload[part]["features"]
        lines.append(f"{part} (slopes on scaled features, then intercept):")
        lines.append("  " + " " * 12 + "".join(f"{f:>10}" for f in [*feats, "1"]))
        lines += [row(k, v) for k, v in payload[part]["coefficients"].items()]
    lines.append("s_tdbm:")
    lines.append(row("S_TDBM", payload["s_tdbm"]["coefficients"]))
    keys = list(payload["loocv_mae"])
    lines.append("cross-validated MAE:" + " " * 2 + "".join(f"{k[:9]:>10}" for k in keys))
    lines.append(row("leave-1-out", [payload["loocv_mae"][k] for k in keys]))
    if payload.get("loco_mae"):
        lines.append(row("leave-clip", [payload["loco_mae"][k] for k in keys]))
    if payload.get("reliability"):
        lines.append(row("kripp. α", [payload["reliability"]["alpha"][k] for k in keys]))
    evr = payload["pca"]["explained_variance_ratio"]
    lines.append("PCA explained variance: " + ", ".join(f"{100 * v:.2f} %" for v in evr))
    return "\n".join(lines)


@commands.command("score")
def score(
    features: Annotated[
        Path, typer.Argument(help="Feature table from `tdbm features` (.parquet or .csv).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Scores table: .csv or .parquet.")],
    model: Annotated[
        str,
        typer.Option(help="'paper-2018', a fit JSON file (tdbm fit --out), latest or a fit id."),
    ] = "paper-2018",
) -> None:
    """Score every row of a feature table with a TDBM model (S_TDBM, behaviours, attention)."""
    from app.services.fitting import score_feature_file

    if out.suffix not in (".parquet", ".csv"):
        fail(f"--out {out}: expected a .parquet or .csv file name")
    with cli_errors():
        scored = score_feature_file(features, out=out, model=model)
    if scored.note:
        typer.echo(scored.note, err=True)
    typer.echo(f"wrote {scored.rows} rows to {out}", err=True)


@commands.command("fit")
def fit(
    out: Annotated[Path | None, typer.Option("--out", help="Write the fit JSON here.")] = None,
    responses: Annotated[
        Path | None,
        typer.Option(
            help="Responses CSV (GET /api/v1/responses?format=csv); fit from files, no DB."
        ),
    ] = None,
    manifest: Annotated[
        Path | None,
        typer.Option(help="Renderer manifest.json with the clips' features (with --responses)."),
    ] = None,
    figures: Annotated[
        Path | None,
        typer.Option(help="Folder to write the figures to (lasso.png, pca_labels.png, ...)."),
    ] = None,
    feature_set: Annotated[
        str,
        typer.Option(help=f"Named feature set: {' | '.join(FEATURE_SETS)}."),
    ] = DEFAULT_FEATURE_SET,
    behavior_features: Annotated[
        str | None,
        typer.Option(help="Comma-separated; default: the paper's set (§IV-C, eqs. 6, 8)."),
    ] = None,
    attention_features: Annotated[
        str | None,
        typer.Option(help="Comma-separated; default: the paper's set (§IV-C, eq. 7)."),
    ] = None,
    n_boot: Annotated[int, typer.Option(help="Bootstrap replicates (participants).")] = 200,
    seed: Annotated[int, typer.Option(help="Bootstrap seed.")] = 0,
    method: Annotated[
        str,
        typer.Option(
            help="lasso_ols (the paper's OLS maps) | ridge | elastic_net (penalty by "
            "inner cross-validation over clips; no bootstrap)."
        ),
    ] = "lasso_ols",
    transforms: Annotated[
        str,
        typer.Option(
            help="declared (each feature's transform, clipped scaled values, short-window "
            "rates shrunk) | linear (none of these)."
        ),
    ] = "declared",
    store: Annotated[
        bool, typer.Option(help="Store the fit in the database (database mode only).")
    ] = True,
) -> None:
    """Refit the TDBM mapping (Lasso, OLS, LOO/LOCO, PCA, S_TDBM, bootstrap, reliability)."""
    if (responses is None) != (manifest is None):
        fail("--responses and --manifest go together (or neither: fit from the database)")
    from app.services.fitting import fit_mapping, fit_params

    with cli_errors():
        params = fit_params(
            feature_set=feature_set, behavior_features=behavior_features,
            attention_features=attention_features, n_boot=n_boot, seed=seed, method=method,
            transforms=transforms,
        )  # fmt: skip
        payload = fit_mapping(
            params, responses=responses, manifest=manifest, store=store, out=out, figures=figures
        )
    typer.echo(summary(payload), err=True)
    if out is not None:
        typer.echo(f"wrote {out}", err=True)
