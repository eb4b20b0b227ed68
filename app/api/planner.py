"""``POST /api/v1/planner/evaluate`` (DESIGN §10): one scene, or ``{"scenes": [...]}``.

The route reads the raw body and answers a pre-serialised JSON response: the planner's own work
is ~1 ms, so FastAPI's generic body handling and ``jsonable_encoder`` would dominate latency.
Requests that may read a stored fit run in the thread pool (the database call blocks); the rest
run on the event loop (pure CPU, no I/O).
"""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from app.services.planner import (
    BatchIn,
    PlannerError,
    SceneIn,
    evaluate_payload,
    needs_database,
)

router = APIRouter(tags=["planner"])

#: Largest body accepted [bytes]: 200 neighbours × 600 history rows fit in about 10 MB.
MAX_BODY_BYTES = 16_000_000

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

_OPENAPI = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {
                    "oneOf": [
                        SceneIn.model_json_schema(ref_template="#/components/schemas/{model}"),
                        BatchIn.model_json_schema(ref_template="#/components/schemas/{model}"),
                    ]
                },
                "example": _EXAMPLE,
            }
        },
    }
}


def _run(payload: Any, sessionmaker: Any) -> bytes:
    try:
        out = evaluate_payload(payload, session=sessionmaker)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False, include_context=False)) from None
    except PlannerError as exc:
        raise HTTPException(exc.status_code, detail=exc.detail) from None
    return json.dumps(out, allow_nan=False, separators=(",", ":")).encode()


@router.post("/planner/evaluate", openapi_extra=_OPENAPI)
async def evaluate(request: Request) -> Response:
    """Scores of every neighbour, costs of every candidate, best candidate per cost.

    A body with ``scenes`` is a batch and answers ``{"results": [...]}``; otherwise it is one
    scene (DESIGN §10). Sizes: ≤ 200 neighbours, ≤ 2,000 candidates, ≤ 600 history rows each,
    ≤ 20 scenes (422 naming the field); a request whose total work exceeds the budget → 413.
    With ``cost: "both"``, ``total_cost`` and ``terms.proximity`` are objects keyed by cost.
    """
    raw = await request.body()
    if len(raw) > MAX_BODY_BYTES:
        raise HTTPException(
            413, detail=f"body is {len(raw):,} bytes; the limit is {MAX_BODY_BYTES:,}"
        )
    try:
        payload = json.loads(raw)
    except RecursionError:
        raise RequestValidationError(
            [{"loc": ("body",), "msg": "body nests too deeply", "type": "json_invalid"}]
        ) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestValidationError(
            [{"loc": ("body",), "msg": f"body is not JSON: {exc}", "type": "json_invalid"}]
        ) from None
    sessionmaker = request.app.state.sessionmaker
    if needs_database(payload):
        body = await run_in_threadpool(_run, payload, sessionmaker)
    else:
        body = _run(payload, None)
    return Response(content=body, media_type="application/json")
