"""Refitting the TDBM mapping from the stored survey, and reading stored fits back.

Keyword-only functions on a SQLAlchemy :class:`~sqlalchemy.orm.Session`; no HTTP here (the
router in :mod:`app.api.fits` turns :class:`~analysis.mapping.MappingError` into 422 and
:class:`FitNotFoundError` into 404).

A refit works in three steps so that concurrent refits cannot corrupt one another:

1. read a consistent snapshot of the responses and their clips' features (one transaction),
   remembering the smallest and largest response id it saw;
2. fit and draw the figures with no transaction open (the slow part);
3. insert the ``fits`` row and its ``fit_figures`` rows in one short transaction; the id comes
   from the database's autoincrement, so two refits get two complete, distinct fits.

Participants who failed any instructed-response attention check are left out of the fit
(their count is stored in the fit's ``notes``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import pandas as pd
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from analysis.errors import FitNotFoundError
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, DEFAULT_FEATURE_SET, FEATURE_KEYS
from analysis.mapping import Fit, FitParams, MappingError, fit_tdbm, paper_2018, rebase
from analysis.mapping.figures import FIGURE_NAMES, render_figures
from analysis.mapping.record import check_feature_set
from app.models import Clip, FitFigure, FitRow, Participant, ResponseRow, utcnow

__all__ = [
    "FitNotFoundError",
    "SurveySnapshot",
    "fit_payload",
    "fit_summaries",
    "figure_png",
    "latest_fit_payload",
    "load_snapshot",
    "paper_model_payload",
    "refit",
]

RATING_KEYS = (*BEHAVIOR_KEYS, *ATTENTION_KEYS)


@dataclass(frozen=True)
class SurveySnapshot:
    """Everything a refit reads from the database.

    Attributes
    ----------
    responses : DataFrame
        ``response_id``, ``participant_id``, ``clip_id`` and the ten rating keys, in id order.
    clip_features : DataFrame
        ``clip_id`` and the raw features of the fit's feature set (NaN where the manifest had
        null) of rated clips.
    n_excluded_participants : int
        Participants left out for failing an attention check.
    assignment_modes : dict of str to int
        Responses per rule that chose their participant's clips (``balanced``, ``adaptive``).
    """

    responses: pd.DataFrame
    clip_features: pd.DataFrame
    n_excluded_participants: int
    assignment_modes: dict[str, int]


def load_snapshot(session: Session, *, feature_set: str = DEFAULT_FEATURE_SET) -> SurveySnapshot:
    """Read every response usable for a fit and the features (of ``feature_set``) of its clips.

    The three queries see one snapshot: SQLite's transactions are serializable (and this
    project opens them with BEGIN IMMEDIATE); on PostgreSQL the transaction is REPEATABLE READ,
    so responses arriving meanwhile are either wholly in or wholly out.
    """
    with session.begin():
        if session.get_bind().dialect.name == "postgresql":
            session.connection(execution_options={"isolation_level": "REPEATABLE READ"})
        failed = set(
            session.scalars(
                select(ResponseRow.participant_id)
                .where(ResponseRow.check_value.is_not(None))
                .where(
                    (ResponseRow.check_answer.is_(None))
                    | (ResponseRow.check_answer != ResponseRow.check_value)
                )
                .distinct()
            )
        )
        columns = [ResponseRow.id, ResponseRow.participant_id, ResponseRow.clip_id]
        columns += [getattr(ResponseRow, k) for k in RATING_KEYS]
        rows = _fetch_plain(session, select(*columns).order_by(ResponseRow.id))
        clip_rows = session.execute(
            select(Clip.clip_id, Clip.features).where(
                Clip.clip_id.in_(select(ResponseRow.clip_id).distinct())
            )
        ).all()
        mode_of = dict(
            session.execute(
                select(Participant.id, Participant.assignment_mode).where(
                    Participant.id.in_(select(ResponseRow.participant_id).distinct())
                )
            ).all()
        )
    names = ["response_id", "participant_id", "clip_id", *RATING_KEYS]
    # Column-wise from the tuples: integers straight into numpy arrays.
    by_column = list(zip(*rows, strict=True)) if rows else [()] * len(names)
    responses = pd.DataFrame(
        {
            name: np.array(col, dtype=object if name in ("participant_id", "clip_id") else int)
            for name, col in zip(names, by_column, strict=True)
        }
    )
    if failed:
        responses = responses[~responses["participant_id"].isin(failed)].reset_index(drop=True)
    keys = check_feature_set(feature_set)
    # A clip imported from a manifest without the extended keys lacks them: refuse to fit
    # the extended set on it rather than treat the keys as undefined.
    lacking = [c for c, feats in clip_rows if any(k not in (feats or {}) for k in keys)]
    if lacking:
        raise MappingError(
            f"{len(lacking)} rated clip(s), e.g. {lacking[:3]}, have no {feature_set!r} features "
            "in their manifest (re-render them with this version, re-import the manifest, or "
            "fit on feature_set 'paper')"
        )
    features = pd.DataFrame(
        [
            {
                "clip_id": clip_id,
                **{k: _feature_value(feats[k], clip_id=clip_id, key=k) for k in keys},
            }
            for clip_id, feats in clip_rows
        ],
        columns=["clip_id", *keys],
    )
    modes = responses["participant_id"].map(mode_of).value_counts()
    return SurveySnapshot(
        responses, features, len(failed), {str(k): int(v) for k, v in modes.items()}
    )


def _feature_value(value: float | None, *, clip_id: str, key: str) -> float:
    """A clip feature from the JSON column: null (undefined) becomes NaN."""
    if value is None:
        return np.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise MappingError(
            f"clip {clip_id!r}: feature {key} = {value!r} is not a number (fix its manifest "
            "and re-import it)"
        ) from None


def _fetch_plain(session: Session, statement: Any) -> list[tuple[Any, ...]]:
    """Rows of a parameterless SELECT as DB-API tuples, inside the session's transaction.

    SQLAlchemy's Row objects cost about as much again as the database's own fetch for 1e5
    responses (measured with bench/fit.py); the selected columns are plain integers and
    strings, which need no result processing on SQLite or PostgreSQL.
    """
    connection = session.connection()
    sql = str(statement.compile(dialect=connection.dialect))
    cursor = connection.connection.cursor()
    try:
        cursor.execute(sql)
        return cast(list[tuple[Any, ...]], cursor.fetchall())  # DB-API rows are tuples
    finally:
        cursor.close()


def refit(
    session: Session, *, params: FitParams | None = None, figures: bool = True
) -> dict[str, Any]:
    """Fit from every stored response, store the fit and its figures, return its payload.

    Parameters
    ----------
    session : Session
        Not inside a transaction (the function opens its own).
    params : FitParams, optional
        Feature sets / thresholds and bootstrap settings; default the paper's feature sets.
    figures : bool
        Draw and store the PNG figures (the payload's ``figures`` lists what was stored).

    Raises
    ------
    MappingError
        When the stored responses cannot give a fit (too few, constant ratings, undefined
        features ...); nothing is stored then.
    """
    params = params or FitParams()
    snapshot = load_snapshot(session, feature_set=params.feature_set)
    if snapshot.responses.empty:
        raise MappingError(
            "no responses are stored yet"
            + (
                f" ({snapshot.n_excluded_participants} participants excluded for failed "
                "attention checks)"
                if snapshot.n_excluded_participants
                else ""
            )
        )
    fit = fit_tdbm(snapshot.responses, snapshot.clip_features, params)
    fit.notes["n_excluded_participants"] = snapshot.n_excluded_participants
    # Adaptive assignment shapes which clips were rated (docs/survey.md): say so in the fit.
    fit.notes["assignment_modes"] = snapshot.assignment_modes
    pngs: dict[str, bytes] = {}
    if figures:
        pngs = render_figures(
            fit,
            snapshot.responses[list(BEHAVIOR_KEYS)].to_numpy(float),
            snapshot.responses[list(ATTENTION_KEYS)].to_numpy(float),
        )
        fit.figures = [name for name in FIGURE_NAMES if name in pngs]
    return store_fit(session, fit, pngs)


def store_fit(session: Session, fit: Fit, pngs: dict[str, bytes]) -> dict[str, Any]:
    """Insert a fit and its figures in one transaction; returns the stored payload (with id)."""
    created = utcnow()
    with session.begin():
        row = FitRow(
            created_at=created,
            n_responses=int(fit.n_responses or 0),
            n_participants=int(fit.n_participants or 0),
            n_clips=int(fit.n_clips or 0),
            response_id_min=fit.response_id_min,
            response_id_max=fit.response_id_max,
            params=fit.params.to_dict() if fit.params else {},
            result={},
        )
        session.add(row)
        session.flush()  # the autoincrement id, inside this transaction
        fit.id = row.id
        fit.created_at = created.isoformat()
        payload = fit.to_dict()
        row.result = payload
        session.add_all(FitFigure(fit_id=row.id, name=n, png=png) for n, png in pngs.items())
    return payload


def fit_summaries(session: Session) -> list[dict[str, Any]]:
    """One line per stored fit, newest first (``GET /fits``)."""
    with session.begin():
        rows = session.execute(
            select(
                FitRow.id,
                FitRow.created_at,
                FitRow.n_responses,
                FitRow.n_participants,
                FitRow.n_clips,
                FitRow.response_id_min,
                FitRow.response_id_max,
                FitRow.params,
            ).order_by(FitRow.id.desc())
        ).all()
        names: dict[int, list[str]] = {}
        for fit_id, name in session.execute(select(FitFigure.fit_id, FitFigure.name)):
            names.setdefault(fit_id, []).append(name)
    return [
        {
            "id": r.id,
            "created_at": r.created_at.isoformat(),
            "n_responses": r.n_responses,
            "n_participants": r.n_participants,
            "n_clips": r.n_clips,
            "response_id_min": r.response_id_min,
            "response_id_max": r.response_id_max,
            "params": r.params,
            "feature_set": (r.params or {}).get("feature_set", DEFAULT_FEATURE_SET),
            "figures": [n for n in FIGURE_NAMES if n in names.get(r.id, [])],
            "url": f"/api/v1/fits/{r.id}",
        }
        for r in rows
    ]


def fit_payload(session: Session, *, fit_id: int) -> dict[str, Any]:
    """The stored §10 payload of fit ``fit_id``."""
    with session.begin():
        result = session.scalar(select(FitRow.result).where(FitRow.id == fit_id))
    if result is None:
        raise FitNotFoundError(f"no fit with id {fit_id}")
    return result


def latest_fit_payload(session: Session) -> dict[str, Any]:
    """The newest stored fit's payload."""
    with session.begin():
        latest = session.scalar(select(func.max(FitRow.id)))
    if latest is None:
        raise FitNotFoundError("no fit is stored yet: POST /api/v1/fits to make one")
    return fit_payload(session, fit_id=latest)


def figure_png(session: Session, *, fit_id: int, name: str) -> bytes:
    """PNG bytes of one stored figure."""
    with session.begin():
        png = session.scalar(
            select(FitFigure.png).where(FitFigure.fit_id == fit_id, FitFigure.name == name)
        )
        exists = png is not None or session.get(FitRow, fit_id) is not None
    if png is None:
        if not exists:
            raise FitNotFoundError(f"no fit with id {fit_id}")
        raise FitNotFoundError(
            f"fit {fit_id} has no figure {name!r}; figures are {list(FIGURE_NAMES)}"
        )
    return png


def paper_model_payload(
    session: Session | None = None, *, scaling: str = "reference"
) -> dict[str, Any]:
    """The built-in ``paper-2018`` model's payload (same shape as a fit).

    ``scaling="reference"`` keeps the committed reference scaling (the sample traffic);
    ``"clips"`` re-bases it on every clip imported into the database (DESIGN §6).
    """
    if scaling == "reference":
        return paper_2018().to_dict()
    if scaling != "clips":
        raise MappingError(f"scaling must be 'reference' or 'clips'; got {scaling!r}")
    assert session is not None, "scaling='clips' reads the clips table"
    with session.begin():
        rows = session.execute(select(Clip.clip_id, Clip.features)).all()
    if not rows:
        raise MappingError("no clips are imported, so there is nothing to re-base the scale on")
    features = pd.DataFrame(
        [
            {k: _feature_value((f or {}).get(k), clip_id=c, key=k) for k in FEATURE_KEYS}
            for c, f in rows
        ],
        columns=list(FEATURE_KEYS),
    )
    return rebase(paper_2018(), features, source=f"the {len(rows)} imported clips").to_dict()
