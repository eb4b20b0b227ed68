"""``tdbm fit``: refit the TDBM mapping offline, from the database or from exported files.

From the database (``TDBM_DATABASE_URL``, the embedded SQLite file by default) it does what
``POST /api/v1/fits`` does: fit every stored response, store the fit with its figures (unless
``--no-store``). From files (``--responses responses.csv --manifest DIR/manifest.json``) it
fits a ``GET /api/v1/responses?format=csv`` export against the clips' features in a renderer
manifest, touching no database.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from analysis.keys import (
    ATTENTION_KEYS,
    BEHAVIOR_KEYS,
    DEFAULT_FEATURE_SET,
    FEATURE_SETS,
    feature_keys,
)
from app.commands.common import cli_errors, fail
from app.commands.features import _write as write_table

if TYPE_CHECKING:
    import pandas as pd

    from analysis.mapping import Fit, FitParams

__all__ = ["fit_from_files", "manifest_features", "register", "score_table", "summary"]


def _features(option: str, text: str | None, feature_set: str) -> tuple[str, ...] | None:
    if text is None:
        return None
    keys = feature_keys(feature_set)
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [n for n in names if n not in keys]
    if unknown or not names:
        raise ValueError(
            f"{option}: unknown feature(s) {unknown} for --feature-set {feature_set}; expected "
            f"some of {keys}"
        )
    return names


def manifest_features(path: Path, feature_set: str = DEFAULT_FEATURE_SET) -> pd.DataFrame:
    """``clip_id`` and the features of ``feature_set`` (NaN for null) of a manifest's clips."""
    import numpy as np
    import pandas as pd

    keys = feature_keys(feature_set)
    try:
        manifest = json.loads(path.read_text())
        clips = manifest["clips"]
    except FileNotFoundError:
        raise ValueError(f"{path}: no such manifest") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a renderer manifest ({exc})") from None
    rows = []
    for i, clip in enumerate(clips):
        feats = clip.get("features") or {}
        missing = [k for k in keys if k not in feats]
        if "clip_id" not in clip or missing:
            raise ValueError(
                f"{path}: clips[{i}] lacks clip_id or feature(s) {missing} of --feature-set "
                f"{feature_set}"
            )
        rows.append(
            {
                "clip_id": clip["clip_id"],
                **{k: np.nan if feats[k] is None else float(feats[k]) for k in keys},
            }
        )
    return pd.DataFrame(rows, columns=["clip_id", *keys])


def _drop_failed_checks(responses: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Leave out participants who failed an attention check, as the service does.

    The export's ``attention_check_passed`` is ``True``/``False`` or empty (no check on that
    page); a CSV without the column is taken as it is.
    """
    if "attention_check_passed" not in responses.columns:
        return responses, 0
    failed_rows = responses["attention_check_passed"].astype(str).str.lower().isin(["false", "0"])
    failed = set(responses.loc[failed_rows, "participant_id"])
    kept = responses[~responses["participant_id"].isin(failed)].reset_index(drop=True)
    return kept, len(failed)


def fit_from_files(
    responses_csv: Path, manifest: Path, params: FitParams
) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Fit a responses export against a manifest; (payload, figures)."""
    import pandas as pd

    from analysis.mapping import fit_tdbm

    try:
        responses = pd.read_csv(responses_csv)
    except FileNotFoundError:
        raise ValueError(f"{responses_csv}: no such file") from None
    except pd.errors.ParserError as exc:
        raise ValueError(f"{responses_csv}: not a CSV file ({exc})") from None
    responses, excluded = _drop_failed_checks(responses)
    fit = fit_tdbm(responses, manifest_features(manifest, params.feature_set), params)
    fit.notes["source"] = {"responses": str(responses_csv), "manifest": str(manifest)}
    fit.notes["n_excluded_participants"] = excluded
    from analysis.mapping.figures import render_figures  # matplotlib: only when fitting

    pngs = render_figures(
        fit,
        responses[list(BEHAVIOR_KEYS)].to_numpy(float),
        responses[list(ATTENTION_KEYS)].to_numpy(float),
    )
    fit.figures = list(pngs)
    return fit.to_dict(), pngs


def fit_from_database(params: FitParams, *, store: bool) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Fit every stored response; store it (like ``POST /fits``) unless ``store`` is False."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.orm import Session

    from analysis.mapping import MappingError, fit_tdbm
    from app.db import DatabaseNotMigratedError, check_migrated, make_engine, redact_url
    from app.services import fits as service
    from app.settings import get_settings

    url = get_settings().database_url
    parsed = make_url(url)
    file_db = parsed.drivername.startswith("sqlite") and parsed.database not in (
        None,
        "",
        ":memory:",
    )
    if file_db and not Path(str(parsed.database)).is_file():
        # Opening would create an empty file; say what to do instead.
        raise ValueError(
            f"no database at {parsed.database} (TDBM_DATABASE_URL={redact_url(url)}); run "
            "`tdbm db upgrade` and collect responses, or fit files with --responses/--manifest"
        )
    engine = make_engine(url)
    try:
        try:
            check_migrated(engine)
        except DatabaseNotMigratedError as exc:
            raise ValueError(str(exc)) from None
        with Session(engine, expire_on_commit=False) as session:
            if store:
                payload = service.refit(session, params=params)
                pngs = {
                    n: service.figure_png(session, fit_id=payload["id"], name=n)
                    for n in payload["figures"]
                }
                return payload, pngs
            snapshot = service.load_snapshot(session, feature_set=params.feature_set)
        if snapshot.responses.empty:
            raise MappingError("no responses are stored yet")
        fit = fit_tdbm(snapshot.responses, snapshot.clip_features, params)
        from analysis.mapping.figures import render_figures  # matplotlib: only when fitting

        pngs = render_figures(
            fit,
            snapshot.responses[list(BEHAVIOR_KEYS)].to_numpy(float),
            snapshot.responses[list(ATTENTION_KEYS)].to_numpy(float),
        )
        fit.figures = list(pngs)
        return fit.to_dict(), pngs
    finally:
        engine.dispose()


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


#: Columns of a feature table that identify a row, copied into ``tdbm score``'s output.
ID_COLUMNS = ("source", "location", "vehicle_id", "start_frame", "end_frame", "t_start", "t_end")


def score_table(features: pd.DataFrame, fit: Fit) -> pd.DataFrame:
    """S_TDBM, the six behaviours and four attentions of every row of a feature table.

    ``imputed_features`` names, per row, the features the model needed that were undefined
    (NaN) and so took the fit's fill value (``;``-separated, empty when none).
    """
    from analysis.mapping import predict

    missing = [k for k in fit.used_features if k not in features.columns]
    if missing:
        raise ValueError(
            f"the feature table lacks {missing}, which model {fit.model!r} (feature set "
            f"{fit.feature_set!r}) uses; compute them with tdbm features --feature-set "
            f"{fit.feature_set}"
        )
    duration = None
    if {"t_start", "t_end"} <= set(features.columns):  # count rates of short windows shrink
        duration = (features["t_end"] - features["t_start"]).to_numpy(float)
    pred = predict(fit, features.reset_index(drop=True), duration_s=duration)
    ids = [c for c in ID_COLUMNS if c in features.columns]
    out = features.loc[:, ids].reset_index(drop=True)
    out["s_tdbm"] = pred.s_tdbm
    for frame in (pred.behavior, pred.attention):
        for key in frame.columns:
            out[key] = frame[key].to_numpy()
    out["imputed_features"] = [";".join(names) for names in pred.imputed]
    return out


def _imputation_note(scores: pd.DataFrame) -> str | None:
    import pandas as pd

    names = [n for cell in scores["imputed_features"] if cell for n in cell.split(";")]
    if not names:
        return None
    counts = pd.Series(names).value_counts()
    rows = int((scores["imputed_features"] != "").sum())
    listed = ", ".join(f"{k} ({v})" for k, v in counts.items())
    return (
        f"note: {rows} of {len(scores)} rows were scored with imputed features (the fit's "
        f"fill values): {listed}; see the imputed_features column"
    )


def register(cli: typer.Typer) -> None:
    @cli.command("score")
    def score(
        features: Annotated[
            Path, typer.Argument(help="Feature table from `tdbm features` (.parquet or .csv).")
        ],
        out: Annotated[Path, typer.Option("--out", help="Scores table: .csv or .parquet.")],
        model: Annotated[
            str,
            typer.Option(
                help="'paper-2018', a fit JSON file (tdbm fit --out), latest or a fit id."
            ),
        ] = "paper-2018",
    ) -> None:
        """Score every row of a feature table with a TDBM model (S_TDBM, behaviours, attention)."""
        import pandas as pd

        from app.services.models import configured_session, resolve_model

        if out.suffix not in (".parquet", ".csv"):
            fail(f"--out {out}: expected a .parquet or .csv file name")
        with cli_errors():
            if not features.is_file():
                raise ValueError(f"{features}: no such feature table")
            try:
                table = (
                    pd.read_parquet(features)
                    if features.suffix == ".parquet"
                    else pd.read_csv(features)
                )
            except (ValueError, OSError, pd.errors.ParserError) as exc:
                raise ValueError(f"{features}: not a feature table ({exc})") from None
            scores = score_table(
                table, resolve_model(model, session=configured_session, files=True)
            )
            write_table(scores, out)
        note = _imputation_note(scores)
        if note:
            typer.echo(note, err=True)
        typer.echo(f"wrote {len(scores)} rows to {out}", err=True)

    @cli.command("fit")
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
            typer.Option(
                help="Renderer manifest.json with the clips' features (with --responses)."
            ),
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
        from analysis.mapping import FitParams
        from analysis.mapping.record import PAPER_ATTENTION_FEATURES, PAPER_BEHAVIOR_FEATURES

        with cli_errors():
            if feature_set not in FEATURE_SETS:
                raise ValueError(
                    f"--feature-set must be one of {' | '.join(FEATURE_SETS)}; got {feature_set!r}"
                )
            params = FitParams(
                behavior_features=_features("--behavior-features", behavior_features, feature_set)
                or PAPER_BEHAVIOR_FEATURES,
                attention_features=_features(
                    "--attention-features", attention_features, feature_set
                )
                or PAPER_ATTENTION_FEATURES,
                n_boot=n_boot,
                seed=seed,
                feature_set=feature_set,
                method=method,
                transforms=transforms,
            )
            if responses is not None and manifest is not None:
                payload, pngs = fit_from_files(responses, manifest, params)
            else:
                payload, pngs = fit_from_database(params, store=store)
            if out is not None:
                tmp = out.with_name(f".{out.name}.tmp")
                tmp.write_text(json.dumps(payload, indent=1) + "\n")
                tmp.replace(out)
            if figures is not None:
                figures.mkdir(parents=True, exist_ok=True)
                for name, png in pngs.items():
                    (figures / f"{name}.png").write_bytes(png)
        typer.echo(summary(payload), err=True)
        if out is not None:
            typer.echo(f"wrote {out}", err=True)
