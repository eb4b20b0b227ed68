"""docs/design.md §10 names every field the REST payloads have, as the code implements them.

The field lists come from the code itself: the pydantic request and response models, the export
columns, a real fit payload (``paper-2018``) and a real planner answer. A field added to a
payload without a line in the design fails here.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import pytest

from analysis.mapping import paper_2018
from app.schemas.fits import FitRequest
from app.schemas.planner import (
    BatchIn,
    CandidateIn,
    EgoIn,
    NeighborIn,
    RoadIn,
    SceneIn,
    ScoresIn,
)
from app.schemas.survey import (
    AttentionCheckOut,
    NextClipOut,
    ParticipantCreated,
    ParticipantIn,
    ParticipantStatus,
    PlaybackEventIn,
    ResponseCreated,
    ResponseIn,
)
from app.services.exports import RESPONSE_COLUMNS
from app.services.planner import evaluate_payload

DESIGN = Path(__file__).resolve().parents[1] / "docs" / "design.md"


def payload_section() -> str:
    text = DESIGN.read_text(encoding="utf-8")
    return text[text.index("\n## 10. ") :]


def undocumented(names: Iterable[str], section: str) -> list[str]:
    """Names that never appear as a whole word in ``section``."""
    return [n for n in names if not re.search(rf"(?<![\w-]){re.escape(n)}(?![\w-])", section)]


@pytest.mark.parametrize(
    "model",
    [
        ParticipantIn,
        ParticipantCreated,
        ParticipantStatus,
        NextClipOut,
        AttentionCheckOut,
        ResponseIn,
        ResponseCreated,
        PlaybackEventIn,
        FitRequest,
        SceneIn,
        BatchIn,
        RoadIn,
        EgoIn,
        NeighborIn,
        ScoresIn,
        CandidateIn,
    ],
    ids=lambda m: m.__name__,
)
def test_request_and_response_models_are_documented(model):
    missing = undocumented(list(model.model_fields), payload_section())
    assert not missing, f"{model.__name__} fields missing from DESIGN §10: {missing}"


def test_export_columns_are_documented():
    missing = undocumented(RESPONSE_COLUMNS, payload_section())
    assert not missing, f"export columns missing from DESIGN §10: {missing}"


def test_fit_payload_keys_are_documented():
    payload = paper_2018().to_dict()
    names = [*payload, *payload["pca"], *payload["behavior"], *payload["s_tdbm"]]
    names += [k for scaling in payload["scaling"].values() for k in scaling]
    missing = undocumented(names, payload_section())
    assert not missing, f"fit payload keys missing from DESIGN §10: {missing}"


def test_planner_answer_keys_are_documented():
    scene = {
        "road": {"lanes": 3},
        "ego": {"x": 0.0, "y": 5.55, "speed": 25.0},
        "neighbors": [
            {
                "id": "7",
                "x": 20.0,
                "y": 5.55,
                "speed": 22.0,
                "scores": {
                    "s_tdbm": -3.0,
                    "following": 1.0,
                    "preceding": 1.0,
                    "adjacent": 1.0,
                    "far": 0.0,
                },
            }
        ],
    }
    answer = evaluate_payload(scene)
    candidate = answer["candidates"][0]
    names = [*answer, *answer["neighbors"][0], *candidate, *candidate["terms"], *answer["best"]]
    names += [k for verdict in answer["safety"].values() for k in verdict]
    missing = undocumented(names, payload_section())
    assert not missing, f"planner answer keys missing from DESIGN §10: {missing}"
    assert "results" in evaluate_payload({"scenes": [scene]})
    assert not undocumented(["results", "scenes"], payload_section())


def test_the_check_sees_a_missing_field():
    assert undocumented(
        ["participant_id", "no_such_field", "token"], '{"participant_id", token}'
    ) == ["no_such_field"]
