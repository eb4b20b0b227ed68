"""Error bodies shared by the exception handlers and the worker processes: one shape for every
422 (``{"detail": [{"field", "loc", "msg", "type"}]}``), matching FastAPI's documented
``HTTPValidationError`` plus a dotted ``field`` that names the culprit plainly."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["error_item", "validation_detail"]

_LOCATIONS = ("body", "query", "path", "header", "cookie")


def error_item(
    field: str, msg: str, type_: str, loc: Iterable[Any] | None = None
) -> dict[str, Any]:
    """One entry of a 422 ``detail`` list."""
    return {
        "field": field,
        "loc": list(loc) if loc is not None else ["body", *field.split(".")] if field else ["body"],
        "msg": msg,
        "type": type_,
    }


def validation_detail(errors: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Pydantic/FastAPI error dicts → the 422 ``detail`` list."""
    out = []
    for error in errors:
        loc = list(error.get("loc", ()))
        field = ".".join(str(p) for p in loc if p not in _LOCATIONS)
        out.append(error_item(field, str(error.get("msg")), str(error.get("type")), loc))
    return out
