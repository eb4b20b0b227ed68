"""Which mapping model a spec names: the one resolver behind every ``--model`` option and the
planner's ``model`` field.

A spec is one of

* ``"paper-2018"``: the published model (no database needed);
* a fit JSON file (``tdbm fit --out``, or a stored row as ``GET /api/v1/fits/{id}`` returns
  it), only where the caller allows files: a command-line user names their own files, but a
  planner request must not make the server read a path it chooses;
* ``"latest"``: the newest stored fit, or a fit id (an int, or a string of digits).

Errors: an :class:`~analysis.errors.InputError` when the spec is wrong (not one of the above,
an unreadable file, a stored fit that cannot be used, a database name without a database), and
:class:`~analysis.errors.FitNotFoundError` when a well-formed spec names a fit that is not
stored. Both are :class:`~analysis.errors.TdbmError`, so a command prints either as one line;
the web app answers them 422 and 404 from ``app.main.ERROR_STATUS``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from functools import lru_cache
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.errors import FitNotFoundError, InputError
from analysis.mapping.errors import MappingError
from analysis.mapping.loading import (
    BUILTIN_MODEL,
    builtin_model,
    looks_like_fit_file,
    read_fit_file,
)
from analysis.mapping.record import Fit

__all__ = ["ModelSpec", "SessionSource", "configured_session", "resolve_model"]

#: What names a model: "paper-2018", "latest", a fit id, or (where allowed) a fit file.
ModelSpec = str | int | Path
#: Where stored fits come from: an open session, a factory that opens one only when a spec
#: needs it (a sessionmaker, :func:`configured_session`), or None (no database here).
SessionSource = Session | Callable[[], AbstractContextManager[Session]] | None

#: The largest id the fits table can hold; a larger one names no fit (and must not reach the
#: database driver, which would refuse it with an error of its own).
_MAX_ID = 2**31 - 1


@contextmanager
def configured_session() -> Iterator[Session]:
    """A session on the configured database (``TDBM_DATABASE_URL``); the engine is disposed
    afterwards, so a command that only reads one fit leaves no pool behind."""
    from app.db import make_engine
    from app.settings import get_settings

    engine = make_engine(get_settings().database_url)
    try:
        with Session(engine) as session:
            yield session
    finally:
        engine.dispose()


def resolve_model(spec: ModelSpec, *, session: SessionSource = None, files: bool = False) -> Fit:
    """The mapping model ``spec`` names (module docstring).

    Parameters
    ----------
    spec : str, int or Path
        ``"paper-2018"``, ``"latest"``, a fit id, or a fit JSON file when ``files``.
    session : Session, session factory or None
        Where ``latest`` and fit ids are looked up; a factory is called only for those.
    files : bool
        Whether ``spec`` may name a file (command-line options: yes; the planner API: no).

    Raises
    ------
    InputError
        The spec is not a model name (the message lists what is accepted), a file cannot be
        read as a fit, a stored fit cannot be used, or the spec needs a database and there is
        none.
    FitNotFoundError
        ``latest`` with no fit stored, or an id that no stored fit has.
    """
    if isinstance(spec, str) and spec == BUILTIN_MODEL:
        return builtin_model()
    if files and isinstance(spec, (str, Path)) and looks_like_fit_file(spec):
        return read_fit_file(spec)
    fit_id = _stored_reference(spec, files=files)
    if session is None:
        raise InputError(
            f"model {str(spec)!r} needs the study's database, which is not available here; "
            f"use {BUILTIN_MODEL!r}" + (" or a fit JSON file" if files else "")
        )
    if isinstance(session, Session):
        return _stored_fit(session, fit_id, spec)
    with session() as opened:
        return _stored_fit(opened, fit_id, spec)


def _stored_reference(spec: ModelSpec, *, files: bool) -> int | None:
    """The fit id ``spec`` names, or None for ``latest``; InputError for anything else."""
    if isinstance(spec, bool):  # a JSON true is an int to Python, but names no fit
        pass
    elif isinstance(spec, int):
        return spec
    elif isinstance(spec, str) and spec == "latest":
        return None
    elif isinstance(spec, str) and spec.isascii() and spec.isdigit():
        return int(spec)
    either = ", a fit id or a fit JSON file" if files else " or a fit id"
    accepted = f"{BUILTIN_MODEL!r}, 'latest'{either}"
    got = f"got {str(spec)!r}" + (" (no such file)" if files else "")
    raise InputError(f"model must be {accepted}; {got}")


def _stored_fit(session: Session, fit_id: int | None, spec: ModelSpec) -> Fit:
    from app.models import FitRow

    if fit_id is None:
        row = session.scalars(select(FitRow).order_by(FitRow.id.desc()).limit(1)).first()
        if row is None:
            raise FitNotFoundError(
                "model 'latest': no fit is stored yet (make one with `tdbm fit` or "
                f"POST /api/v1/fits, or use {BUILTIN_MODEL!r})"
            )
    else:
        row = session.get(FitRow, fit_id) if 0 < fit_id <= _MAX_ID else None
        if row is None:
            raise FitNotFoundError(f"model {str(spec)!r}: no fit with that id")
    try:
        return _fit_from_result(row.id, str(row.created_at), json.dumps(row.result, sort_keys=True))
    except MappingError as exc:
        raise InputError(f"model {str(spec)!r}: stored fit {row.id} is unusable: {exc}") from None


@lru_cache(maxsize=64)
def _fit_from_result(fit_id: int, created_at: str, result_json: str) -> Fit:
    """A stored fit, built once per (id, time, content): the planner reads the same fit for
    every request, and building one parses every coefficient."""
    return Fit.from_dict(json.loads(result_json))
