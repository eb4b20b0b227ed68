"""``POST /api/v1/planner/evaluate`` (DESIGN §10): one scene, or ``{"scenes": [...]}``."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, HTTPException
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from app.api.deps import SessionDep
from app.services.planner import (
    BatchIn,
    PlannerError,
    SceneIn,
    check_work,
    evaluate_batch,
    evaluate_scene,
)

router = APIRouter(tags=["planner"])

_EXAMPLE = {
    "road": {"lanes": 3, "lane_width": 3.7},
    "ego": {"x": 0, "y": 5.55, "speed": 25, "heading": 0, "lane": 2},
    "neighbors": [
        {
            "id": "7",
            "x": 20,
            "y": 5.55,
            "speed": 22,
            "lane": 2,
            "scores": {
                "s_tdbm": -3.0,
                "following": 1.2,
                "preceding": 0.8,
                "adjacent": 1.0,
                "far": -0.5,
            },
        }
    ],
    "model": "paper-2018",
    "cost": "both",
    "horizon_s": 3.0,
    "candidates": None,
}


@router.post("/planner/evaluate")
def evaluate(
    session: SessionDep,
    payload: dict[str, Any] = Body(openapi_examples={"scene": {"value": _EXAMPLE}}),
) -> dict[str, Any]:
    """Scores of every neighbour, costs of every candidate, best candidate per cost.

    A body with ``scenes`` is a batch and answers ``{"results": [...]}``; otherwise it is one
    scene (DESIGN §10). Sizes: ≤ 200 neighbours, ≤ 2,000 candidates, ≤ 600 history rows each,
    ≤ 20 scenes (422 naming the field); a request whose total work exceeds the budget → 413.
    """
    try:
        if "scenes" in payload:
            batch = BatchIn.model_validate(payload)
            return evaluate_batch(batch, session=session)
        scene = SceneIn.model_validate(payload)
        check_work([scene])
        return evaluate_scene(scene, session=session)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False, include_context=False)) from None
    except PlannerError as exc:
        raise HTTPException(exc.status_code, detail=exc.detail) from None
