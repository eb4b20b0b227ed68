"""``POST /api/v1/planner/evaluate`` (DESIGN §10): one scene, or ``{"scenes": [...]}``.

The route reads the raw body and answers a pre-serialised JSON response: the planner's own work
is ~1 ms, so FastAPI's generic body handling and ``jsonable_encoder`` would dominate latency.
Bodies of at most ``PLANNER_INLINE_BYTES`` without any ``history`` run in the app process (on
the event loop, or in the thread pool when they may read a stored fit); larger bodies and
histories (each neighbour's trajectory goes through the feature pipeline) run in a heavy-work
process (app.heavy), so a 14 MB batch never holds up the participants. The body limit
(``Settings.planner_max_body_bytes``, 413 naming it) is enforced before the body is read
(app.web.limits).
"""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from app.api.errors import error_item, validation_detail
from app.heavy import PLANNER_INLINE_BYTES, worker_sessionmaker
from app.schemas.planner import BatchIn, SceneIn
from app.services.planner import evaluate_payload, needs_database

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


def _schema_of(model: Any) -> dict[str, Any]:
    # Nested models (ScoresIn, NeighborIn, ...) live under "$defs"; the route publishes them
    # as components (below) so every "$ref" of the request schema resolves.
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    schema.pop("$defs", None)
    return schema


def _components() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for model in (SceneIn, BatchIn):
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.get("$defs", {}))
        out[model.__name__] = _schema_of(model)
    return out


PLANNER_COMPONENTS = _components()

_OPENAPI = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {
                    "oneOf": [
                        {"$ref": "#/components/schemas/SceneIn"},
                        {"$ref": "#/components/schemas/BatchIn"},
                    ]
                },
                "example": _EXAMPLE,
            }
        },
    },
    "responses": {
        "200": {"description": "scores, candidate costs and the best candidate per cost"},
        "404": {"description": "the named model (a fit id, or 'latest') does not exist"},
        "413": {"description": "the body, or the work it asks for, is over the limit"},
        "422": {"description": "a field is missing, mistyped, out of range or over a limit"},
        "503": {"description": "every heavy-work process is busy (Retry-After)"},
    },
}


def parse_body(raw: bytes) -> tuple[Any, str | None]:
    """(the JSON of a planner body, None), or (None, why it cannot be read): not JSON, not
    UTF-8, nested too deeply, or an integer longer than Python converts
    (``sys.get_int_max_str_digits()``, 4,300 digits)."""
    try:
        return json.loads(raw), None
    except RecursionError:
        return None, "body nests too deeply"
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, f"body is not JSON: {exc}"
    except ValueError as exc:  # the integer-length limit of int()
        return None, f"body holds a number this API cannot read: {exc}"


def _reply(status: int, detail: Any) -> tuple[int, bytes]:
    return status, json.dumps({"detail": detail}).encode()


def evaluate_raw(raw: bytes, sessionmaker: Any) -> tuple[int, bytes]:
    """(status, JSON body) for a raw request body, or the service's error raised.

    A body that is not JSON or breaks the schema is answered here (422 with the detail list);
    the service's own errors (analysis.errors: PayloadError, WorkLimitError, FitNotFoundError)
    propagate to the app's handler, which answers them from ``app.main.ERROR_STATUS``, from a
    heavy-work process too (they pickle with their message). Anything else is a bug: a 500.
    """
    payload, unreadable = parse_body(raw)
    if unreadable is not None:
        return _reply(422, [error_item("", unreadable, "json_invalid")])
    try:
        out = evaluate_payload(payload, session=sessionmaker)
    except ValidationError as exc:
        return _reply(422, validation_detail(exc.errors(include_url=False, include_context=False)))
    return 200, json.dumps(out, allow_nan=False, separators=(",", ":")).encode()


def evaluate_in_worker(raw: bytes) -> tuple[int, bytes]:
    """:func:`evaluate_raw` in a heavy-work process, with that process's database sessions."""
    return evaluate_raw(raw, worker_sessionmaker())


def _has_history(payload: Any) -> bool:
    scenes = payload.get("scenes") if isinstance(payload, dict) else None
    items = scenes if isinstance(scenes, list) else [payload]
    return any(
        isinstance(n, dict) and n.get("history") is not None
        for s in items
        if isinstance(s, dict) and isinstance(s.get("neighbors"), list)
        for n in s["neighbors"]
    )


@router.post("/planner/evaluate", openapi_extra=_OPENAPI)
async def evaluate(request: Request) -> Response:
    """Scores of every neighbour, costs of every candidate, best candidate per cost.

    A body with ``scenes`` is a batch and answers ``{"results": [...]}``; otherwise it is one
    scene (DESIGN §10). Sizes: ≤ 200 neighbours, ≤ 2,000 candidates, ≤ 600 history rows each,
    ≤ 20 scenes (422 naming the field); a request whose total work exceeds the budget → 413.
    With ``cost: "both"``, ``total_cost`` and ``terms.proximity`` are objects keyed by cost.
    """
    raw = await request.body()
    heavy = len(raw) > PLANNER_INLINE_BYTES
    payload: Any = None
    if not heavy:
        payload, _ = parse_body(raw)  # when unreadable, evaluate_raw answers with the reason
        heavy = _has_history(payload)
    if heavy:
        status, body = await request.app.state.heavy.run(evaluate_in_worker, raw)
    elif payload is not None and needs_database(payload):
        status, body = await run_in_threadpool(evaluate_raw, raw, request.app.state.sessionmaker)
    else:
        status, body = evaluate_raw(raw, None)
    return Response(content=body, status_code=status, media_type="application/json")
