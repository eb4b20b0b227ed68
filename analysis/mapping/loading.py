"""A mapping model named without a database: the built-in ``paper-2018`` or a fit JSON file.

This is the part of model resolution that the science layer can use on its own (the closed-loop
scripts, for example). ``app.services.models.resolve_model`` adds the names that need the
study's database (``latest`` and fit ids) on top of it, so every ``--model`` option and the
planner read a spec by the same rules and fail with the same errors.

A fit file is what ``tdbm fit --out`` writes or ``GET /api/v1/fits/{id}`` returns; a file that
holds a stored row (``{"result": {...}, ...}`` without a top-level ``model``) is unwrapped.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from analysis.errors import InputError
from analysis.mapping.errors import MappingError
from analysis.mapping.model import paper_2018
from analysis.mapping.record import Fit

__all__ = ["BUILTIN_MODEL", "builtin_model", "load_model", "looks_like_fit_file", "read_fit_file"]

#: The name of the published model (paper eqs. 6-8), usable before any study has run.
BUILTIN_MODEL = "paper-2018"


@lru_cache(maxsize=1)
def builtin_model() -> Fit:
    """The published model, built once per process (callers only read it)."""
    return paper_2018()


def looks_like_fit_file(spec: str | Path) -> bool:
    """Whether ``spec`` names a file rather than a model: a ``.json`` name (read, so that a
    mistyped path is reported as a missing file) or any existing file."""
    path = Path(spec)
    return path.suffix == ".json" or path.is_file()


def read_fit_file(path: str | Path) -> Fit:
    """The fit in a JSON file.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it (missing, not JSON, not a fit).
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"model {str(path)!r}: no such fit file") from None
    except (OSError, ValueError) as exc:  # ValueError: not UTF-8, not JSON
        raise InputError(f"model {str(path)!r}: cannot read a fit JSON ({exc})") from None
    if isinstance(doc, dict) and "result" in doc and "model" not in doc:
        doc = doc["result"]  # a stored row's wrapper
    if not isinstance(doc, dict):
        raise InputError(f"model {str(path)!r}: not a fit (the JSON is not an object)")
    try:
        return Fit.from_dict(doc)
    except (MappingError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"model {str(path)!r}: not a fit ({exc})") from None


def load_model(spec: str | Path) -> Fit:
    """The model ``spec`` names: ``"paper-2018"`` or a fit JSON file.

    Raises
    ------
    InputError
        When ``spec`` is neither, or the file cannot be read as a fit.
    """
    if str(spec) == BUILTIN_MODEL:
        return builtin_model()
    if not looks_like_fit_file(spec):
        raise InputError(
            f"model must be {BUILTIN_MODEL!r} or a fit JSON file; got {str(spec)!r} (no such file)"
        )
    return read_fit_file(spec)
