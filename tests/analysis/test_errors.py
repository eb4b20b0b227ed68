"""The one exception tree (analysis.errors): every error under TdbmError, each class defined once,
the docstring's drawing equal to the classes' real parents, and errors that survive pickling (the
web app's heavy work sends them back from other processes)."""

from __future__ import annotations

import ast
import pickle
import re
from pathlib import Path

import pytest

import analysis.errors as errors
from analysis.errors import TdbmError

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("analysis", "app", "renderer")
#: Exception classes allowed outside analysis/errors.py, with why.
ALLOWED_ELSEWHERE = {
    # The request-limits middleware's own refusal, raised and caught inside one ASGI call
    # before any route runs: it carries its HTTP status by design (it is the HTTP layer).
    ("app/web/limits.py", "_Refused"),
    # The fast path of `tdbm db upgrade` saying it cannot tell: its caller always catches it
    # and runs Alembic instead, so it never reaches a user (a signal, not an error).
    ("app/revision.py", "RevisionUnknown"),
}

TREE_CLASSES = [
    obj
    for name in errors.__all__
    if isinstance(obj := getattr(errors, name), type) and issubclass(obj, BaseException)
]


def _exception_classes() -> list[tuple[str, str]]:
    """(module path, class name) of every class in the packages that derives from an exception
    or warning by its written bases (names ending in Error/Exception/Warning, or a tree class)."""
    tree_names = {c.__name__ for c in TREE_CLASSES}
    found = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if not isinstance(node, ast.ClassDef):
                    continue
                bases = [ast.unparse(b).rsplit(".", 1)[-1] for b in node.bases]
                if any(b.endswith(("Error", "Exception")) or b in tree_names for b in bases):
                    found.append((str(path.relative_to(REPO)), node.name))
    return found


def test_every_exception_class_is_defined_once_and_in_the_tree_module() -> None:
    found = _exception_classes()
    names = [name for _, name in found]
    twice = sorted({n for n in names if names.count(n) > 1})
    assert twice == [], [(p, n) for p, n in found if n in twice]
    elsewhere = [
        (path, name)
        for path, name in found
        if path != "analysis/errors.py" and (path, name) not in ALLOWED_ELSEWHERE
    ]
    assert elsewhere == [], f"exception classes outside analysis/errors.py: {elsewhere}"
    # The scan sees the tree module itself (so it is not vacuous).
    assert {n for p, n in found if p == "analysis/errors.py"} == {c.__name__ for c in TREE_CLASSES}


def test_every_error_of_the_module_is_a_tdbm_error() -> None:
    assert len(TREE_CLASSES) >= 30
    for cls in TREE_CLASSES:
        assert issubclass(cls, TdbmError), cls


@pytest.mark.parametrize(
    ("name", "builtin"),
    [
        # Callers (and tests) catch these as the built-in kinds they were before the tree.
        ("TrackDataError", ValueError),
        ("MappingError", ValueError),
        ("ScoreError", ValueError),
        ("SceneError", ValueError),
        ("ManifestError", ValueError),
        ("SelectionError", ValueError),
        ("FitNotFoundError", LookupError),
        ("SimulationError", RuntimeError),
        ("DatabaseNotMigratedError", RuntimeError),
        ("ConfigurationError", RuntimeError),
    ],
)
def test_errors_keep_the_builtin_kind_callers_catch(name: str, builtin: type) -> None:
    assert issubclass(getattr(errors, name), builtin)


def _drawn_parents() -> dict[str, str]:
    """Child → parent as the module docstring draws them (depth = column of the name)."""
    doc = errors.__doc__ or ""
    drawing = doc.split("::", 1)[1].split("\n\n", 2)[1]
    parents: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    for line in drawing.splitlines():
        m = re.search(r"[A-Z][A-Za-z]+", line)
        assert m, line
        col, name = m.start(), m.group()
        while stack and stack[-1][0] >= col:
            stack.pop()
        if stack:
            parents[name] = stack[-1][1]
        stack.append((col, name))
    return parents


def test_the_docstring_draws_the_real_tree() -> None:
    drawn = _drawn_parents()
    real = {}
    for cls in TREE_CLASSES:
        if cls is TdbmError:
            continue
        (parent,) = [b for b in cls.__bases__ if issubclass(b, TdbmError)]
        real[cls.__name__] = parent.__name__
    assert drawn == real


def test_errors_pickle_with_their_fields() -> None:
    track = errors.TrackDataError("bad speed", source="a.csv", line=3, column="speed")
    back = pickle.loads(pickle.dumps(track))
    assert type(back) is errors.TrackDataError
    assert (str(back), back.source, back.line, back.column, back.reason) == (
        "a.csv, line 3, column 'speed': bad speed",
        "a.csv",
        3,
        "speed",
        "bad speed",
    )
    invalid = pickle.loads(pickle.dumps(errors.InvalidResponseError("watched_s", "too short")))
    assert (invalid.field, invalid.detail) == ("watched_s", "too short")
    plain = pickle.loads(pickle.dumps(errors.PayloadError("model 'x': no such model")))
    assert type(plain) is errors.PayloadError and plain.detail == "model 'x': no such model"
