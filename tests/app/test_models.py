"""The one model resolver (app.services.models.resolve_model) and its database-free part
(analysis.mapping.loading): every spec, every error, and that a planner spec never reads a
file."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from analysis.errors import FitNotFoundError, InputError
from analysis.mapping import paper_2018
from analysis.mapping.loading import load_model, read_fit_file
from app.cli import cli
from app.models import FitRow
from app.services.models import resolve_model


def _shifted_payload(shift: float = 10.0) -> dict[str, object]:
    payload = paper_2018().to_dict()
    payload["s_tdbm"]["coefficients"][-1] += shift  # distinguishable from the paper's
    return payload


def _intercept(fit: object) -> float:
    return float(fit.s_tdbm.matrix[0, -1])  # type: ignore[attr-defined]


PAPER_INTERCEPT = _intercept(paper_2018())


def test_paper_2018_needs_nothing() -> None:
    assert _intercept(resolve_model("paper-2018")) == PAPER_INTERCEPT
    assert _intercept(load_model("paper-2018")) == PAPER_INTERCEPT


def test_fit_files_and_stored_row_wrappers(tmp_path: Path) -> None:
    plain = tmp_path / "fit.json"
    plain.write_text(json.dumps(_shifted_payload()))
    wrapped = tmp_path / "row.json"
    wrapped.write_text(json.dumps({"id": 3, "result": _shifted_payload()}))
    for path in (plain, wrapped, str(plain)):
        assert _intercept(resolve_model(path, files=True)) == PAPER_INTERCEPT + 10.0
        assert _intercept(load_model(path)) == PAPER_INTERCEPT + 10.0


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such fit file"),
        ("{not json", "cannot read a fit JSON"),
        ("[1, 2]", "not a fit (the JSON is not an object)"),
        ('{"model": "x"}', "not a fit (fit payload lacks field 'scaling')"),
    ],
)
def test_a_bad_fit_file_is_an_input_error_naming_it(
    tmp_path: Path, content: str | None, message: str
) -> None:
    path = tmp_path / "fit.json"
    if content is not None:
        path.write_text(content)
    for read in (read_fit_file, load_model, lambda p: resolve_model(p, files=True)):
        with pytest.raises(InputError, match=re.escape(message)) as info:
            read(path)
        assert str(path) in str(info.value)


def test_a_spec_that_is_no_model_lists_what_is_accepted(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"got 'nope' \(no such file\)"):
        resolve_model("nope", files=True)
    with pytest.raises(InputError, match="model must be 'paper-2018' or a fit JSON file"):
        load_model("latest")  # the science layer has no database
    with pytest.raises(InputError, match=r"^model must be 'paper-2018', 'latest' or a fit id"):
        resolve_model("nope")
    for spec in ("²", "-1", "1.5", True):  # digits Python's int() refuses; no ints
        with pytest.raises(InputError, match="model must be"):
            resolve_model(spec)  # type: ignore[arg-type]


def test_files_are_read_only_where_the_caller_allows_them(tmp_path: Path) -> None:
    path = tmp_path / "fit.json"
    path.write_text(json.dumps(_shifted_payload()))
    with pytest.raises(InputError, match="model must be 'paper-2018', 'latest' or a fit id"):
        resolve_model(str(path))  # a planner request's spec: a path is just a bad name


def test_a_database_spec_without_a_database_is_an_input_error() -> None:
    for spec in ("latest", "3", 3):
        with pytest.raises(InputError, match="needs the study's database"):
            resolve_model(spec)


def test_latest_and_ids_come_from_the_fits_table(db_session: Session) -> None:
    with pytest.raises(FitNotFoundError, match="no fit is stored yet"):
        resolve_model("latest", session=db_session)
    row = FitRow(n_responses=1, n_participants=1, n_clips=1, params={}, result=_shifted_payload())
    db_session.add(row)
    db_session.commit()
    for spec in ("latest", row.id, str(row.id)):
        assert _intercept(resolve_model(spec, session=db_session)) == PAPER_INTERCEPT + 10.0
    for spec in (row.id + 1, 2**31, 10**30, 0):
        with pytest.raises(FitNotFoundError, match="no fit with that id"):
            resolve_model(spec, session=db_session)


def test_an_unusable_stored_fit_is_an_input_error(db_session: Session) -> None:
    row = FitRow(n_responses=1, n_participants=1, n_clips=1, params={}, result={"model": "x"})
    db_session.add(row)
    db_session.commit()
    with pytest.raises(InputError, match=f"stored fit {row.id} is unusable"):
        resolve_model(row.id, session=db_session)


def test_a_session_factory_is_opened_only_when_the_spec_needs_it(db_session: Session) -> None:
    opened: list[int] = []

    @contextmanager
    def factory() -> Iterator[Session]:
        opened.append(1)
        yield db_session

    resolve_model("paper-2018", session=factory)
    assert opened == []
    with pytest.raises(FitNotFoundError):
        resolve_model("latest", session=factory)
    assert opened == [1]


def test_tdbm_score_takes_the_same_specs(tmp_path: Path) -> None:
    # The command's --model goes through the same resolver: its errors are one line, exit 2.
    table = tmp_path / "features.csv"
    table.write_text("v_avg\n25.0\n")
    r = CliRunner().invoke(
        cli, ["score", str(table), "--out", str(tmp_path / "s.csv"), "--model", "nope"]
    )
    assert r.exit_code == 2
    assert "model must be 'paper-2018', 'latest', a fit id or a fit JSON file" in r.output
