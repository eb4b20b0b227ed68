"""The TDBM mapping refitted offline, and feature tables scored with a model.

What ``tdbm fit`` and ``tdbm score`` do, without the printing. :func:`fit_mapping` fits from
the database (``TDBM_DATABASE_URL``: what ``POST /api/v1/fits`` does, storing the fit unless
told not to, :func:`fit_from_database`) or from exported files (a responses CSV against a
renderer manifest, no database, :func:`fit_from_files`) and writes the fit JSON and figures.
:func:`score_feature_file` scores every row of a feature table (:func:`score_table`). pandas,
SQLAlchemy and the fitting code load inside the functions, so importing this module costs
nothing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from analysis.errors import InputError
from analysis.keys import (
    ATTENTION_KEYS,
    BEHAVIOR_KEYS,
    DEFAULT_FEATURE_SET,
    FEATURE_SETS,
    feature_keys,
)
from app.services.feature_tables import write_table

if TYPE_CHECKING:
    import pandas as pd

    from analysis.mapping import Fit, FitParams

__all__ = [
    "ID_COLUMNS",
    "ScoreRun",
    "fit_from_database",
    "fit_from_files",
    "fit_mapping",
    "fit_params",
    "imputation_note",
    "manifest_features",
    "parse_feature_list",
    "score_feature_file",
    "score_table",
]


def parse_feature_list(option: str, text: str | None, feature_set: str) -> tuple[str, ...] | None:
    if text is None:
        return None
    keys = feature_keys(feature_set)
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [n for n in names if n not in keys]
    if unknown or not names:
        raise InputError(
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
        raise InputError(f"{path}: no such manifest") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a renderer manifest ({exc})") from None
    rows = []
    for i, clip in enumerate(clips):
        feats = clip.get("features") or {}
        missing = [k for k in keys if k not in feats]
        if "clip_id" not in clip or missing:
            raise InputError(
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


def _with_figures(fit: Fit, responses: pd.DataFrame) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The fit's payload and its figures (PNG bytes by name), drawn from ``responses``."""
    from analysis.mapping.figures import render_figures  # matplotlib: only when fitting

    pngs = render_figures(
        fit,
        responses[list(BEHAVIOR_KEYS)].to_numpy(float),
        responses[list(ATTENTION_KEYS)].to_numpy(float),
    )
    fit.figures = list(pngs)
    return fit.to_dict(), pngs


def fit_from_files(
    responses_csv: Path, manifest: Path, params: FitParams
) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Fit a responses export against a manifest; (payload, figures)."""
    import pandas as pd

    from analysis.mapping import fit_tdbm

    try:
        responses = pd.read_csv(responses_csv)
    except FileNotFoundError:
        raise InputError(f"{responses_csv}: no such file") from None
    except pd.errors.ParserError as exc:
        raise InputError(f"{responses_csv}: not a CSV file ({exc})") from None
    responses, excluded = _drop_failed_checks(responses)
    fit = fit_tdbm(responses, manifest_features(manifest, params.feature_set), params)
    fit.notes["source"] = {"responses": str(responses_csv), "manifest": str(manifest)}
    fit.notes["n_excluded_participants"] = excluded
    return _with_figures(fit, responses)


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
        raise InputError(
            f"no database at {parsed.database} (TDBM_DATABASE_URL={redact_url(url)}); run "
            "`tdbm db upgrade` and collect responses, or fit files with --responses/--manifest"
        )
    engine = make_engine(url)
    try:
        try:
            check_migrated(engine)
        except DatabaseNotMigratedError as exc:
            raise InputError(str(exc)) from None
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
        return _with_figures(
            fit_tdbm(snapshot.responses, snapshot.clip_features, params), snapshot.responses
        )
    finally:
        engine.dispose()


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
        raise InputError(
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


def imputation_note(scores: pd.DataFrame) -> str | None:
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


def fit_params(
    *,
    feature_set: str,
    behavior_features: str | None,
    attention_features: str | None,
    n_boot: int,
    seed: int,
    method: str,
    transforms: str,
) -> FitParams:
    """The fit's parameters from the command line's terms: comma-separated feature lists
    (None: the paper's) of the named ``feature_set``."""
    from analysis.mapping import FitParams
    from analysis.mapping.record import PAPER_ATTENTION_FEATURES, PAPER_BEHAVIOR_FEATURES

    if feature_set not in FEATURE_SETS:
        raise InputError(
            f"--feature-set must be one of {' | '.join(FEATURE_SETS)}; got {feature_set!r}"
        )
    return FitParams(
        behavior_features=parse_feature_list("--behavior-features", behavior_features, feature_set)
        or PAPER_BEHAVIOR_FEATURES,
        attention_features=parse_feature_list(
            "--attention-features", attention_features, feature_set
        )
        or PAPER_ATTENTION_FEATURES,
        n_boot=n_boot,
        seed=seed,
        feature_set=feature_set,
        method=method,
        transforms=transforms,
    )


def fit_mapping(
    params: FitParams,
    *,
    responses: Path | None = None,
    manifest: Path | None = None,
    store: bool = True,
    out: Path | None = None,
    figures: Path | None = None,
) -> dict[str, Any]:
    """Fit from ``responses`` and ``manifest`` when both are given, else from the database;
    write the payload to ``out`` (atomically) and the figures into ``figures`` when given;
    return the payload."""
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
    return payload


@dataclass(frozen=True)
class ScoreRun:
    """A written scores table: its number of rows, and the imputation note (None: none)."""

    rows: int
    note: str | None


def _read_feature_table(path: Path) -> pd.DataFrame:
    import pandas as pd

    if not path.is_file():
        raise InputError(f"{path}: no such feature table")
    try:
        return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except (ValueError, OSError, pd.errors.ParserError) as exc:
        raise InputError(f"{path}: not a feature table ({exc})") from None


def score_feature_file(features: Path, *, out: Path, model: str) -> ScoreRun:
    """Score every row of the feature table ``features`` with ``model`` (``paper-2018``, a fit
    JSON file, ``latest`` or a fit id) and write the scores to ``out``."""
    from app.services.models import configured_session, resolve_model

    table = _read_feature_table(features)
    scores = score_table(table, resolve_model(model, session=configured_session, files=True))
    write_table(scores, out)
    return ScoreRun(rows=len(scores), note=imputation_note(scores))
