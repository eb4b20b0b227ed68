"""Researcher routes: exports in JSON and CSV with attention-check flags, clip list, 401."""

from __future__ import annotations

import csv
import io
from typing import Any

from fastapi.testclient import TestClient

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS
from app.text import normalise_platform_id
from tests.app.test_survey_api import answer, start


def test_researcher_routes_are_401_without_token(client: TestClient) -> None:
    for path in ("/api/v1/responses", "/api/v1/responses?format=csv", "/api/v1/clips"):
        assert client.get(path).status_code == 401
        wrong = client.get(path, headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 401


def test_clips_lists_features_and_response_counts(
    client: TestClient, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    pid, auth, _ = start(client)
    clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
    client.post("/api/v1/responses", json=answer(pid, clip), headers=auth)
    rows = client.get("/api/v1/clips", headers=admin_headers).json()
    assert [r["clip_id"] for r in rows] == imported_clips
    for row in rows:
        assert list(row["features"]) == list(FEATURE_KEYS)
        assert row["n_responses"] == (1 if row["clip_id"] == clip else 0)
        assert row["video_url"] == f"/media/clips/{row['clip_id']}/video.mp4"
        for key in ("vehicle_id", "source", "start_frame", "end_frame", "duration_s"):
            assert key in row


def test_exports_flag_attention_checks(
    client: TestClient,
    make_settings: Any,
    imported_clips: list[str],
    admin_headers: dict[str, str],
) -> None:
    from app.main import create_app

    settings = make_settings(attention_checks=2, clips_per_participant=3)
    with TestClient(create_app(settings), base_url="https://testserver") as c:
        pid, auth, total = start(c)
        expected_flags = []
        for _ in range(total):
            nxt = c.get(f"/api/v1/participants/{pid}/next", headers=auth).json()
            check = nxt["attention_check"]
            body = answer(pid, nxt["clip_id"])
            if check is None:
                expected_flags.append((nxt["clip_id"], None))
            else:
                assert check["instructed_label"] in check["prompt"]
                missing = c.post("/api/v1/responses", json=body, headers=auth)
                assert missing.status_code == 422
                assert missing.json()["detail"][0]["field"] == "attention_check"
                # answer the first check right and the second wrong
                right = not any(flag is not None for _, flag in expected_flags)
                value = check["instructed_value"] if right else -check["instructed_value"]
                body["attention_check"] = value
                expected_flags.append((nxt["clip_id"], right))
            assert c.post("/api/v1/responses", json=body, headers=auth).status_code == 201
        rows = c.get("/api/v1/responses?format=json", headers=admin_headers).json()
        assert [(r["clip_id"], r["attention_check_passed"]) for r in rows] == expected_flags
        assert sum(r["attention_check_value"] is not None for r in rows) == 2

        text = c.get("/api/v1/responses?format=csv", headers=admin_headers)
        assert text.headers["content-type"].startswith("text/csv")
        table = list(csv.DictReader(io.StringIO(text.text)))
    assert len(table) == 3
    header = list(table[0])
    assert header[:5] == ["response_id", "participant_id", "clip_id", "created_at", "watched_s"]
    assert header[5:15] == [*BEHAVIOR_KEYS, *ATTENTION_KEYS]
    assert [row["attention_check_passed"] for row in table] == [
        "" if flag is None else str(flag) for _, flag in expected_flags
    ]
    assert {row["participant_id"] for row in table} == {pid}
    assert [int(row["aggressive"]) for row in table] == [2, 2, 2]


def test_unknown_export_format_is_422(client: TestClient, admin_headers: dict[str, str]) -> None:
    r = client.get("/api/v1/responses?format=xml", headers=admin_headers)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "format"


def test_openapi_lists_the_design_routes(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    for path, method in [
        ("/api/v1/participants", "post"),
        ("/api/v1/participants/{participant_id}", "get"),
        ("/api/v1/participants/{participant_id}/next", "get"),
        ("/api/v1/responses", "post"),
        ("/api/v1/responses", "get"),
        ("/api/v1/clips", "get"),
    ]:
        assert method in paths[path], (path, method)
    assert client.get("/docs").status_code == 200


#: The classic CSV-injection payloads (OWASP): formulas, DDE, and the tab / CR variants.
FORMULA_PAYLOADS = [
    "=1+1",
    '=HYPERLINK("https://evil.example/?leak="&A1,"Click")',
    "=cmd|' /C calc'!A0",
    "+1+1",
    "-2+3",
    "@SUM(1+1)*cmd|' /C calc'!A0",
    "\t=1+1",
    "\r=1+1",
]


def test_csv_export_neutralises_spreadsheet_formulas(
    client: TestClient, imported_clips: list[str], admin_headers: dict[str, str]
) -> None:
    people = {}
    for payload in FORMULA_PAYLOADS + ["pid-plain"]:
        pid, auth, _ = start(client, external_id=payload, study_id=payload, session_id="s-1")
        clip = client.get(f"/api/v1/participants/{pid}/next", headers=auth).json()["clip_id"]
        body = answer(pid, clip)  # ratings include -3 and -2: numbers, never prefixed
        assert client.post("/api/v1/responses", json=body, headers=auth).status_code == 201
        people[pid] = payload
    text = client.get("/api/v1/responses?format=csv", headers=admin_headers).text
    rows = list(csv.DictReader(io.StringIO(text, newline="")))
    assert len(rows) == len(people)
    for row in rows:
        payload = people[row["participant_id"]]
        expected = payload if payload == "pid-plain" else "'" + payload
        # external_id is stored normalised (stripped: "\t=1+1" is "=1+1"), study_id as given.
        stored_id = normalise_platform_id(payload)
        assert stored_id is not None
        expected_id = stored_id if payload == "pid-plain" else "'" + stored_id
        assert row["external_id"] == expected_id and row["study_id"] == expected, row
        assert row["session_id"] == "s-1"
        assert (row["timid"], row["far"]) == ("-3", "-2")
    # No cell of the file starts a formula any more.
    for row in rows:
        for cell in row.values():
            assert not cell.startswith(("=", "+", "@", "\t", "\r")), cell
            assert not cell.startswith("-") or cell.lstrip("-").replace(".", "").isdigit(), cell
    # The JSON export keeps the exact values.
    exact = {
        r["participant_id"]: r["external_id"]
        for r in client.get("/api/v1/responses", headers=admin_headers).json()
    }
    assert exact == {pid: normalise_platform_id(payload) for pid, payload in people.items()}
