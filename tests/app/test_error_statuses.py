"""The app's one table of error statuses (app.main.ERROR_STATUS) and what is not in it: every
class of the tree answers its status, and anything unexpected (a bare ValueError from a library
bug included) is a logged 500 with a generic body, never a 4xx."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

import analysis.errors as errors
from app.main import ERROR_STATUS, INTERNAL_ERROR_DETAIL, status_of

#: Written out by hand from the tree's docstring: class → the status a client must see.
EXPECTED = {
    "InputError": 422,
    "TrackDataError": 422,
    "MappingError": 422,
    "ScoreError": 422,
    "SceneError": 422,
    "PayloadError": 422,
    "WorkLimitError": 413,
    "ManifestError": 422,
    "SelectionError": 422,
    "InvalidResponseError": 422,
    "ControlCharacterError": 422,
    "AuthenticationError": 401,
    "UnknownTokenError": 401,
    "NotPermittedError": 403,
    "NotAssignedError": 403,
    "WrongParticipantError": 403,
    "NotFoundError": 404,
    "FitNotFoundError": 404,
    "ConflictError": 409,
    "ResponseConflictError": 409,
    "ResumeNeedsSessionError": 409,
    "AlreadyStartedError": 409,
    "UnavailableError": 503,
    "NoClipsError": 503,
    "HeavyBusyError": 503,
    # The server's own failures: a 500 like any bug (the client can do nothing about them).
    "TdbmError": 500,
    "DependencyError": 500,
    "SimulationError": 500,
    "RaterSimulationError": 500,
    "SetupError": 500,
    "ConfigurationError": 500,
    "DatabaseNotMigratedError": 500,
}


def test_every_class_of_the_tree_has_its_status() -> None:
    tree = {name for name in errors.__all__ if name.endswith("Error")}
    assert tree == set(EXPECTED), tree ^ set(EXPECTED)
    for name, status in EXPECTED.items():
        cls = getattr(errors, name)
        exc = cls.__new__(cls)  # the status depends on the class only
        assert status_of(exc) == status, name


@pytest.mark.parametrize("exc", [ValueError("a bug"), RuntimeError("a bug"), KeyError("x")])
def test_builtin_errors_are_500(exc: Exception) -> None:
    assert status_of(exc) == 500


def test_the_table_holds_only_tree_classes() -> None:
    # A built-in kind in the table (ValueError: 422) would make every library bug "bad input".
    assert all(issubclass(cls, errors.TdbmError) for cls in ERROR_STATUS)


@pytest.fixture
def unraising_client(app: FastAPI) -> Iterator[TestClient]:
    # The default TestClient re-raises a server error in the test; a real client sees the 500.
    with TestClient(app, base_url="https://testserver", raise_server_exceptions=False) as client:
        yield client


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize(
    "exc",
    [
        ValueError("operands could not be broadcast together"),
        RuntimeError("unexpected state"),
        errors.SimulationError("SUMO is not installed"),
    ],
)
def test_an_unexpected_error_is_a_logged_500_with_a_generic_body(
    unraising_client: TestClient,
    admin_headers: dict[str, str],
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    exc: Exception,
) -> None:
    from app.services import fits

    def broken(session: object) -> list[object]:
        raise exc

    monkeypatch.setattr(fits, "fit_summaries", broken)
    with caplog.at_level(logging.ERROR, logger="tdbm.app"):
        r = unraising_client.get("/api/v1/fits", headers=admin_headers)
    assert r.status_code == 500
    assert r.json() == {"detail": INTERNAL_ERROR_DETAIL}
    assert str(exc) not in r.text  # what went wrong stays in the log
    (record,) = [rec for rec in caplog.records if rec.name == "tdbm.app"]
    assert record.levelno == logging.ERROR
    assert type(exc).__name__ in record.getMessage()
    assert "GET /api/v1/fits" in record.getMessage()
    assert record.exc_info is not None and record.exc_info[1] is exc


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_value_error_inside_the_planner_library_is_500_not_422(
    unraising_client: TestClient, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from app.services import planner

    def broken(*args: object, **kwargs: object) -> None:
        raise ValueError("shapes (3,) and (4,) not aligned")

    monkeypatch.setattr(planner, "evaluate", broken)
    with caplog.at_level(logging.ERROR, logger="tdbm.app"):
        r = unraising_client.post("/api/v1/planner/evaluate", json=_scene())
    assert r.status_code == 500, r.text
    assert r.json() == {"detail": INTERNAL_ERROR_DETAIL}
    assert any("ValueError" in rec.getMessage() for rec in caplog.records)


def _scene(**over: object) -> dict[str, object]:
    body: dict[str, object] = {
        "road": {"lanes": 3, "lane_width": 3.7},
        "ego": {"x": 0, "y": 5.55, "speed": 25, "lane": 2},
        "neighbors": [{"id": "7", "x": 12, "y": 5.55, "speed": 25}],
        "cost": "autonovi",
        "horizon_s": 3.0,
    }
    body.update(over)
    return body


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_real_bad_planner_input_is_still_422_in_the_usual_shape(client: TestClient) -> None:
    # The library's own check (SceneError): the TDBM cost with a neighbour without scores.
    r = client.post("/api/v1/planner/evaluate", json=_scene(cost="tdbm"))
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["field"] == "" and item["loc"] == ["body"] and item["type"] == "value_error"
    assert "['7']" in item["msg"] and "scores" in item["msg"]
    # The service's own check (PayloadError), in a batch: the message names the scene.
    features = {"s_center": 1.0, "v_nei": 10.0, "s_front": 20.0, "v_avg": 25.0, "j_l": 0.3}
    bad_model = _scene(
        model="no-such-model",
        neighbors=[{"id": "f", "x": 40, "y": 9.25, "speed": 28, "features": features}],
    )
    r = client.post("/api/v1/planner/evaluate", json={"scenes": [_scene(), bad_model]})
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["msg"].startswith("model must be 'paper-2018', 'latest' or a fit id")


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_domain_error_from_a_heavy_worker_keeps_its_status(client: TestClient) -> None:
    # A history sends the scene to a heavy-work process; its PayloadError comes back pickled.
    history = [[0.1 * i, 2.0 * i, 5.55, 20.0] for i in range(30)]
    body = _scene(
        model="no-such-model",
        neighbors=[{"id": "h", "x": 60, "y": 5.55, "speed": 20, "history": history}],
    )
    r = client.post("/api/v1/planner/evaluate", json=body)
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["type"] == "value_error" and "no-such-model" in item["msg"]


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_not_found_fit_is_404_with_its_message(
    client: TestClient, admin_headers: dict[str, str]
) -> None:
    r = client.get("/api/v1/fits/12345", headers=admin_headers)
    assert r.status_code == 404
    assert r.json() == {"detail": "no fit with id 12345"}
