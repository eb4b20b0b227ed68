"""Planner service: request payloads (DESIGN §10) to :func:`analysis.navigation.evaluate`.

Knows nothing of HTTP: it checks the work budget (:data:`LIMITS`; the schemas of
:mod:`app.schemas.planner` check fields and sizes), resolves the model (``"paper-2018"``,
``"latest"`` or a fit id, from the ``fits`` table: :func:`app.services.models.resolve_model`),
computes neighbour scores from ``scores``, ``features`` or ``history``, evaluates and shapes
the response. Problems raise errors of the tree in :mod:`analysis.errors` with a message naming
the field: :class:`PayloadError` (the request cannot be evaluated), :class:`WorkLimitError` (it
asks for too much work), :class:`InputError` (the model spec is wrong, or the stored fit it
names is unusable), :class:`FitNotFoundError` (the model names no stored fit). The app maps
them to statuses (``app.main.ERROR_STATUS``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy.orm import Session

from analysis.errors import FitNotFoundError, InputError, PayloadError, SceneError, WorkLimitError
from analysis.keys import ATTENTION_KEYS
from analysis.navigation import (
    POLICIES,
    Ego,
    Neighbor,
    NeighborScores,
    PlannerConfig,
    PlannerRoad,
    Scene,
    ScoreError,
    evaluate,
    observed_acceleration,
    scores_from_features,
    scores_from_histories,
)
from app.schemas.planner import LIMITS, BatchIn, SceneIn

if TYPE_CHECKING:  # imported when a model is first needed (start-up time)
    from analysis.mapping.record import Fit

__all__ = [
    "LIMITS",
    "PLANNER_ERRORS",
    "PayloadError",
    "WorkLimitError",
    "check_work",
    "evaluate_batch",
    "evaluate_payload",
    "evaluate_scene",
    "needs_database",
]


#: Every error the planner service raises on purpose (``except PLANNER_ERRORS``): InputError
#: covers PayloadError, WorkLimitError and the model resolver's errors.
PLANNER_ERRORS = (InputError, FitNotFoundError)


def _steps(s: SceneIn) -> int:
    return round(s.horizon_s / s.dt)


def check_work(scenes: Sequence[SceneIn]) -> None:
    """Raise :class:`WorkLimitError` when candidates × neighbours × steps exceed the budget."""
    work = 0
    for s in scenes:
        k = len(s.candidates) if s.candidates is not None else 40  # default set ≤ 40
        work += k * max(1, len(s.neighbors)) * _steps(s)
    if work > LIMITS.work:
        raise WorkLimitError(
            f"request needs {work:,} candidate×neighbour×step evaluations; the limit is "
            f"{LIMITS.work:,} (fewer candidates, neighbours, scenes or a shorter horizon)",
        )


# --- evaluation -------------------------------------------------------------------------------


def _neighbour_scores(
    s: SceneIn, fit_loader: Callable[[], Fit], where: str
) -> list[NeighborScores | None]:
    out: list[NeighborScores | None] = [None] * len(s.neighbors)
    by_features: list[int] = []
    by_history: list[int] = []
    for i, nb in enumerate(s.neighbors):  # ≤ 200 records: sorting inputs by kind, not maths
        if nb.scores is not None:
            out[i] = NeighborScores.from_mapping(nb.scores.model_dump())
        elif nb.features is not None:
            by_features.append(i)
        elif nb.history is not None:
            by_history.append(i)
    try:
        if by_features:
            got = scores_from_features(
                fit_loader(), [s.neighbors[i].features or {} for i in by_features]
            )
            for i, sc in zip(by_features, got, strict=True):
                out[i] = sc
        if by_history:
            # The one scoring path (the closed loop's too): same reference window, and the
            # ego's own history on the same clock when the scene gives it.
            got = scores_from_histories(
                fit_loader(),
                [np.asarray(s.neighbors[i].history, dtype=np.float64) for i in by_history],
                ego=None if s.ego.history is None else np.asarray(s.ego.history, dtype=float),
                lane_width=s.road.lane_width,
                lanes=s.road.lanes,
                lengths=[s.neighbors[i].length for i in by_history],
                widths=[s.neighbors[i].width for i in by_history],
                ego_length=s.ego.length,
                ego_width=s.ego.width,
            )
            for i, sc in zip(by_history, got, strict=True):
                out[i] = sc
    except ScoreError as exc:
        raise PayloadError(f"{where}neighbors: {exc}") from None
    return out


SessionFactory = Callable[[], Session]


def evaluate_scene(
    s: SceneIn,
    *,
    session: Session | SessionFactory | None = None,
    config: PlannerConfig = PlannerConfig(),
    where: str = "",
) -> dict[str, Any]:
    """Evaluate one validated scene and return the §10 response object.

    A neighbour the TDBM cost needs but nothing scored is refused here, naming the payload's
    fields that would score it; the library's other scene checks (:class:`SceneError`) are
    answered as a :class:`PayloadError` naming the scene.
    """
    policies = POLICIES if s.cost == "both" else (s.cost,)
    fit_cache: list[Fit] = []

    def fit_loader() -> Fit:
        if not fit_cache:
            # Imported here: the mapping package loads when a scene first needs a model (the
            # app's start-up time). A factory opens a session only when the model needs the
            # database; files are never read for a request (the spec is the client's).
            from app.services.models import resolve_model

            fit_cache.append(resolve_model(s.model, session=session))
        return fit_cache[0]

    scores = _neighbour_scores(s, fit_loader, where)
    if "tdbm" in policies:
        # The library refuses this too, but only the payload knows the three fields that give
        # a neighbour its scores, and a caller needs them named.
        missing = [str(nb.id) for nb, sc in zip(s.neighbors, scores, strict=True) if sc is None]
        if missing:
            raise PayloadError(
                f"{where}neighbors {missing[:10]}: the TDBM cost needs `scores`, `features` or "
                "`history` for every neighbour (or ask for cost 'autonovi')",
            )
    scene = _scene(s, scores, _accelerations(s, config))
    try:
        ev = evaluate(scene, policies=policies, config=config, controls=_controls(s))
    except SceneError as exc:  # the library's own input checks, phrased for the caller
        raise PayloadError(f"{where}{exc}") from None
    imputed = [None if sc is None else list(sc.imputed) for sc in scores]
    out = _response(ev, policies, imputed)
    # The feature set of the model that scored neighbours from features or histories (null
    # when every neighbour came with its scores and no model was loaded).
    out["feature_set"] = fit_cache[0].feature_set if fit_cache else None
    return out


def _scene(
    s: SceneIn, scores: Sequence[NeighborScores | None], accelerations: Sequence[float]
) -> Scene:
    """The planner library's scene from the validated request, with each neighbour's scores
    and acceleration."""
    road, ego = s.road, s.ego
    return Scene(
        road=PlannerRoad(
            lanes=road.lanes,
            lane_width=road.lane_width,
            speed_limit=road.speed_limit,
            route_lane=road.route_lane,
        ),
        ego=Ego(
            x=ego.x,
            y=ego.y,
            speed=ego.speed,
            heading=ego.heading,
            lane=ego.lane,
            accel=ego.accel,
            steer=ego.steer,
            desired_speed=ego.desired_speed,
            length=ego.length,
            width=ego.width,
        ),
        neighbors=[
            Neighbor(
                id=str(nb.id),
                x=nb.x,
                y=nb.y,
                speed=nb.speed,
                heading=nb.heading,
                lane=nb.lane,
                length=nb.length,
                width=nb.width,
                scores=sc,
                accel=acc,
            )
            for nb, sc, acc in zip(s.neighbors, scores, accelerations, strict=True)
        ],
        horizon_s=s.horizon_s,
        dt=s.dt,
    )


def _controls(s: SceneIn) -> tuple[list[str], np.ndarray, np.ndarray] | None:
    """The request's own candidates as (ids, steer, accel) arrays; None: the default set."""
    if s.candidates is None:
        return None
    return (
        [str(c.id) for c in s.candidates],
        np.array([c.steer for c in s.candidates], dtype=np.float64),
        np.array([c.accel for c in s.candidates], dtype=np.float64),
    )


def _accelerations(s: SceneIn, config: PlannerConfig) -> list[float]:
    """Each neighbour's acceleration [m/s²]: as given, else observed over the last
    ``accel_window_s`` of its history (the closed loop's rule), else 0."""
    hist = [
        np.asarray(nb.history, dtype=np.float64) if nb.accel is None and nb.history else None
        for nb in s.neighbors
    ]
    seen = observed_acceleration(hist, config.safety)
    return [float(nb.accel) if nb.accel is not None else float(a)
            for nb, a in zip(s.neighbors, seen, strict=True)]  # fmt: skip


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _response(
    ev: Any, policies: Sequence[str], imputed: Sequence[list[str] | None]
) -> dict[str, Any]:
    both = len(policies) > 1
    neighbors = [
        {
            "id": nid,
            "s_tdbm": _num(ev.s_tdbm[i]),
            "attention": {k: _num(ev.attention[i, j]) for j, k in enumerate(ATTENTION_KEYS)},
            "risk": _num(ev.risk[i]),
            # features the model needed but the neighbour's features/history left undefined
            # (filled with the fit's values); null where the neighbour has no scores
            "imputed_features": imputed[i],
        }
        for i, nid in enumerate(ev.neighbor_ids)
    ]
    st = ev.candidates.states
    # Convert whole columns once; the per-candidate loop below only assembles dicts.
    end_x, end_y = st.x[:, -1].tolist(), st.y[:, -1].tolist()
    end_lane = ev.candidates.end_lane.tolist()
    free = ev.collision_free.tolist()
    rss = ev.rss_admissible.tolist()
    terms = {k: v.tolist() for k, v in ev.terms.items()}
    total = {p: ev.total[p].tolist() for p in policies}
    cands = []
    for i, cid in enumerate(ev.candidates.ids):
        prox: Any = (
            {p: terms[f"proximity_{p}"][i] for p in policies}
            if both
            else terms[f"proximity_{policies[0]}"][i]
        )
        cands.append(
            {
                "id": cid,
                "end_lane": end_lane[i],
                "end_x": end_x[i],
                "end_y": end_y[i],
                "collision_free": free[i],
                "rss_safe": rss[i],
                "total_cost": {p: total[p][i] for p in policies} if both else total[policies[0]][i],
                "terms": {
                    "proximity": prox,
                    "lane_change": terms["lane_change"][i],
                    "route": terms["route"][i],
                    "smoothness": terms["smoothness"][i],
                    "speed": terms["speed"][i],
                },
            }
        )
    return {
        "neighbors": neighbors,
        "candidates": cands,
        "best": {p: ev.candidates.ids[ev.best[p]] for p in policies},
        "best_collision_free": {p: bool(ev.collision_free[ev.best[p]]) for p in policies},
        # the safety layer's verdict per cost: a calling service sees overrides and emergencies
        "safety": {
            p: {
                "overridden": ev.safety[p].overridden,
                "reason": ev.safety[p].reason,
                "cost_choice": ev.candidates.ids[ev.safety[p].cost_choice],
            }
            for p in policies
        },
        "emergency": ev.emergency,
        "rss_violated": ev.rss_violated,
    }


def needs_database(payload: Any) -> bool:
    """Whether a raw payload may read the ``fits`` table (a stored model and derived scores)."""
    scenes = payload.get("scenes") if isinstance(payload, dict) else None
    items = scenes if isinstance(scenes, list) else [payload]
    return any(isinstance(s, dict) and s.get("model", "paper-2018") != "paper-2018" for s in items)


def evaluate_payload(
    payload: Any, *, session: Session | SessionFactory | None = None
) -> dict[str, Any]:
    """Validate and evaluate a raw JSON payload: a scene, or ``{"scenes": [...]}``.

    Raises
    ------
    pydantic.ValidationError
        A field is missing, mistyped, out of range or over a size limit.
    WorkLimitError
        The request asks for more work than the budget.
    FitNotFoundError
        The model names no stored fit.
    InputError
        The model spec is wrong, or the stored fit it names is unusable.
    PayloadError
        The request cannot be evaluated (neighbours that cannot be scored).
    """
    if isinstance(payload, dict) and "scenes" in payload:
        return evaluate_batch(BatchIn.model_validate(payload), session=session)
    scene = SceneIn.model_validate(payload)
    check_work([scene])
    return evaluate_scene(scene, session=session)


def evaluate_batch(
    batch: BatchIn,
    *,
    session: Session | SessionFactory | None = None,
    config: PlannerConfig = PlannerConfig(),
) -> dict[str, Any]:
    """Evaluate every scene of a batch: ``{"results": [...]}`` in order."""
    check_work(batch.scenes)
    return {
        "results": [
            evaluate_scene(s, session=session, config=config, where=f"scenes[{i}].")
            for i, s in enumerate(batch.scenes)
        ]
    }
