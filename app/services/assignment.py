"""Which clips a new participant rates: ``TDBM_ASSIGNMENT=balanced|adaptive``.

The rules themselves are pure functions in :mod:`analysis.mapping.assignment`; this module
feeds them from the database, inside the participant's start transaction (which holds the
assignment lock, so concurrent starts see each other's holds either way).

* ``balanced`` (default): :func:`balanced_choice`, the clips of lowest load
  (:func:`analysis.mapping.assignment.choose_balanced` over the clips in sorted-id order).
* ``adaptive``: :func:`analysis.mapping.assignment.choose_adaptive` over the design rows of the
  active clips, built from the *behaviour features the study's model uses*: those of the latest
  stored fit (and its feature set), or the paper's five before any fit exists. The loads (stored
  responses + held assignments) make up the information matrix, so every start sees every
  rating stored so far and every clip assigned but not yet rated.

The design rows cost one read of the clips' features; they are cached per process and rebuilt
when the active clips, their last import, or the latest fit change (two cheap queries per
start find that out).

When the adaptive rule cannot run (no clip has a value of a feature the model uses, a constant
feature), the participant gets the balanced rule and the reason is logged; the participant's
``assignment_mode`` says which rule chose their clips, and the exports and fits carry it.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Literal

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from analysis.mapping.assignment import AdaptiveRule, choose_adaptive, choose_balanced, design_rows
from analysis.mapping.errors import MappingError
from analysis.mapping.record import FitParams
from app.models import Clip, FitRow, Participant, ResponseRow
from app.settings import Settings

__all__ = [
    "ASSIGNMENT_MODES",
    "AssignmentMode",
    "AssignmentSummary",
    "adaptive_rule",
    "assignment_summary",
    "balanced_choice",
    "choose_clips",
]

log = logging.getLogger("tdbm.assignment")

AssignmentMode = Literal["balanced", "adaptive"]
ASSIGNMENT_MODES: tuple[AssignmentMode, ...] = ("balanced", "adaptive")


def adaptive_rule(settings: Settings) -> AdaptiveRule:
    """The adaptive rule's constraints from the settings (``TDBM_ADAPTIVE_*``)."""
    return AdaptiveRule(
        random_share=settings.adaptive_random_share,
        min_per_clip=settings.adaptive_min_per_clip,
        max_load_ratio=settings.adaptive_max_load_ratio,
    )


@dataclass(frozen=True)
class _Design:
    key: tuple[object, ...]
    clip_ids: tuple[str, ...]
    features: tuple[str, ...]
    rows: np.ndarray | None  # None: the rule cannot run (``reason`` says why)
    reason: str | None


_cache: dict[str, _Design] = {}  # one entry per database URL
_cache_lock = threading.Lock()


def _model_features(session: Session, fit_id: int | None) -> tuple[str, ...]:
    """The behaviour features of fit ``fit_id``, or the paper's when there is no fit."""
    if fit_id is not None:
        result = session.scalar(select(FitRow.result).where(FitRow.id == fit_id)) or {}
        features = tuple((result.get("behavior") or {}).get("features") or ())
        if features:
            return features
    return tuple(FitParams().behavior_features or ())


def _design(session: Session, clip_ids: tuple[str, ...]) -> _Design:
    fit_id = session.scalar(select(func.max(FitRow.id)))
    imported = session.scalar(select(func.max(Clip.imported_at)))
    key = (clip_ids, imported, fit_id)
    url = str(session.get_bind().engine.url)
    with _cache_lock:
        cached = _cache.get(url)
    if cached is not None and cached.key == key:
        return cached
    features = _model_features(session, fit_id)
    stored = dict(
        session.execute(select(Clip.clip_id, Clip.features).where(Clip.clip_id.in_(clip_ids))).all()
    )
    raw = np.array(
        [[_num((stored.get(c) or {}).get(k)) for k in features] for c in clip_ids], dtype=float
    )
    rows: np.ndarray | None
    try:
        rows, reason = design_rows(raw, features), None
    except MappingError as exc:
        rows, reason = None, f"the adaptive rule cannot use features {list(features)}: {exc}"
    design = _Design(key, clip_ids, features, rows, reason)
    with _cache_lock:
        _cache[url] = design
    return design


def _num(value: object) -> float:
    try:
        return float("nan") if value is None else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return float("nan")


def balanced_choice(loads: dict[str, int], n: int, rng: np.random.Generator) -> list[str]:
    """The balanced rule on the database's clip → load mapping: the ``n`` clips of lowest load,
    in a random order drawn from ``rng``.

    The rule is :func:`analysis.mapping.assignment.choose_balanced` (tested and benchmarked
    there); this only fixes the clip order it sees. The ids are sorted so that the tie-break
    keys, drawn one per clip in that order, depend on the participant's seed alone and not on
    the order the database returned the clips in.
    """
    clip_ids = sorted(loads)
    load = np.array([loads[c] for c in clip_ids], dtype=float)
    return [clip_ids[i] for i in choose_balanced(load, n, rng)]


def choose_clips(
    session: Session,
    settings: Settings,
    loads: dict[str, int],
    rng: np.random.Generator,
) -> tuple[list[str], AssignmentMode]:
    """A new participant's clips in presentation order, and the rule that chose them.

    Parameters
    ----------
    session : Session
        Inside the start's write transaction.
    settings : Settings
        ``assignment`` picks the rule; ``clips_per_participant`` how many clips.
    loads : dict of str to int
        Active clip id → load (stored responses + held assignments).
    rng : numpy Generator
        The participant's own generator.
    """
    n = settings.clips_per_participant
    if settings.assignment == "adaptive":
        clip_ids = tuple(sorted(loads))
        design = _design(session, clip_ids)
        if design.rows is not None:
            load = np.array([loads[c] for c in clip_ids], dtype=float)
            picked = choose_adaptive(design.rows, load, n, adaptive_rule(settings), rng)
            return [clip_ids[i] for i in picked], "adaptive"
        log.warning("adaptive assignment fell back to balanced: %s", design.reason)
    return balanced_choice(loads, n, rng), "balanced"


@dataclass(frozen=True)
class AssignmentSummary:
    """What the dashboard shows about assignment.

    Attributes
    ----------
    mode : {"balanced", "adaptive"}
        The rule new participants get (``TDBM_ASSIGNMENT``).
    rule : AdaptiveRule or None
        The adaptive rule's constraints (None in balanced mode).
    participants_by_mode : dict of str to int
        Participants started under each rule.
    ratings_per_clip : (int, float, int) or None
        Min, median and max stored responses per active clip (None: no active clip).
    minimum : int
        The adaptive rule's minimum ratings per clip (``TDBM_ADAPTIVE_MIN_PER_CLIP``).
    clips_below_minimum : int
        Active clips with fewer stored responses than ``minimum``.
    fit_id : int or None
        The latest fit, whose intervals ``mean_interval_width`` summarises.
    mean_interval_width : float or None
        Mean width of the 95 % participant-bootstrap intervals of ``B_behavior`` (its slopes
        and intercepts, in rating points per scaled feature) in the latest fit; None when
        there is no fit or it has no bootstrap.
    """

    mode: str
    rule: AdaptiveRule | None
    participants_by_mode: dict[str, int]
    ratings_per_clip: tuple[int, float, int] | None
    minimum: int
    clips_below_minimum: int
    fit_id: int | None
    mean_interval_width: float | None


def assignment_summary(session: Session, settings: Settings) -> AssignmentSummary:
    """The dashboard's assignment panel (reads only)."""
    counts = (
        select(Clip.clip_id, func.count(ResponseRow.id))
        .outerjoin(ResponseRow, ResponseRow.clip_id == Clip.clip_id)
        .where(Clip.active)
        .group_by(Clip.clip_id)
    )
    per_clip = np.array([n for _, n in session.execute(counts)], dtype=int)
    by_mode = dict(
        session.execute(
            select(Participant.assignment_mode, func.count()).group_by(Participant.assignment_mode)
        ).all()
    )
    fit_id = session.scalar(select(func.max(FitRow.id)))
    width = None
    if fit_id is not None:
        result = session.scalar(select(FitRow.result).where(FitRow.id == fit_id)) or {}
        width = _mean_behavior_width(result)
    return AssignmentSummary(
        mode=settings.assignment,
        rule=adaptive_rule(settings) if settings.assignment == "adaptive" else None,
        participants_by_mode={str(k): int(v) for k, v in by_mode.items()},
        ratings_per_clip=(
            (int(per_clip.min()), float(np.median(per_clip)), int(per_clip.max()))
            if per_clip.size
            else None
        ),
        minimum=settings.adaptive_min_per_clip,
        clips_below_minimum=int((per_clip < settings.adaptive_min_per_clip).sum()),
        fit_id=None if fit_id is None else int(fit_id),
        mean_interval_width=width,
    )


def _mean_behavior_width(result: dict[str, object]) -> float | None:
    """Mean ``high − low`` over the behaviour map's bootstrap intervals of a fit payload."""
    boot = result.get("bootstrap")
    if not isinstance(boot, dict) or not isinstance(boot.get("behavior"), dict):
        return None
    widths = [
        hi - lo
        for bounds in boot["behavior"].values()
        for lo, hi in zip(bounds["low"], bounds["high"], strict=True)
        if lo is not None and hi is not None
    ]
    return float(np.mean(widths)) if widths else None
