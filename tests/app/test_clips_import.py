"""Clips enter from a renderer manifest; bad manifests are refused naming the clip and field."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS
from app.models import Clip
from app.services.clips import ManifestError, import_manifest


def _edit(path: Path, change: Any) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_import_stores_every_clip_then_is_idempotent(
    tmp_path: Path, db_session: Session, write_manifest: Any
) -> None:
    manifest = write_manifest(tmp_path / "m", 3)
    first = import_manifest(db_session, manifest)
    again = import_manifest(db_session, manifest)
    assert (first.added, again.added, again.unchanged) == (3, 0, 3)
    clip = db_session.get(Clip, "clip-001")
    assert clip is not None
    assert clip.video_path == str((tmp_path / "m" / "clip-001.mp4").resolve())
    assert (clip.vehicle_id, clip.start_frame, clip.end_frame, clip.duration_s) == (
        101,
        10,
        29,
        2.0,
    )


def test_import_keeps_null_features(
    tmp_path: Path, db_session: Session, write_manifest: Any
) -> None:
    from analysis.keys import FEATURE_KEYS

    feats = [{k: (None if k == "v_front" else 1.5) for k in FEATURE_KEYS}]
    import_manifest(db_session, write_manifest(tmp_path / "m", 1, features=feats))
    clip = db_session.get(Clip, "clip-000")
    assert clip is not None and clip.features["v_front"] is None and clip.features["v_avg"] == 1.5


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["clips"][1].update(video="../../etc/passwd"), "clips[1] ('clip-001').video"),
        (lambda d: d["clips"][1].update(video="missing.mp4"), "does not exist"),
        (lambda d: d["clips"][0]["features"].pop("s_center"), "clips[0] ('clip-000').features"),
        (lambda d: d["clips"][0]["features"].update(speed=1), "unknown ['speed']"),
        (lambda d: d["clips"][2].update(duration_s=-1), "clips[2] ('clip-002').duration_s"),
        (lambda d: d["clips"][2].update(clip_id="../x"), "clip_id"),
        (lambda d: d["clips"][2].update(clip_id="clip-000"), "appears twice"),
        (lambda d: d["clips"][0].pop("vehicle_id"), "clips[0] ('clip-000').vehicle_id"),
        (lambda d: d.update(schema_version=2), "schema_version 2"),
    ],
)
def test_import_refuses_bad_manifest_and_stores_nothing(
    tmp_path: Path, engine: Any, write_manifest: Any, change: Any, message: str
) -> None:
    manifest = write_manifest(tmp_path / "m", 3)
    _edit(manifest, change)
    db_session = Session(engine)  # the app's transactional engine, not the autocommit one
    with pytest.raises(
        ManifestError,
        match=message.replace("[", r"\[")
        .replace("(", r"\(")
        .replace(")", r"\)")
        .replace("]", r"\]")
        .replace(".", r"\."),
    ):
        import_manifest(db_session, manifest)
    db_session.rollback()
    assert db_session.scalars(select(Clip)).all() == []
    db_session.close()


def test_import_refuses_not_json(tmp_path: Path, db_session: Session) -> None:
    bad = tmp_path / "manifest.json"
    bad.write_text("{not json")
    with pytest.raises(ManifestError, match="not readable JSON"):
        import_manifest(db_session, bad)


def test_import_deactivates_clips_dropped_from_manifest(
    tmp_path: Path, db_session: Session, write_manifest: Any
) -> None:
    manifest = write_manifest(tmp_path / "m", 3)
    import_manifest(db_session, manifest)
    _edit(manifest, lambda d: d["clips"].pop(0))
    report = import_manifest(db_session, manifest)
    assert report.deactivated == 1
    active = db_session.scalars(select(Clip.clip_id).where(Clip.active)).all()
    assert sorted(active) == ["clip-001", "clip-002"]


def test_clips_dir_is_imported_at_startup(
    tmp_path: Path, make_settings: Any, write_manifest: Any, admin_headers: dict[str, str]
) -> None:
    from fastapi.testclient import TestClient

    from app.main import create_app

    write_manifest(tmp_path / "startup", 2)
    app = create_app(make_settings(clips_dir=tmp_path / "startup"))
    with TestClient(app, base_url="https://testserver") as client:
        rows = client.get("/api/v1/clips", headers=admin_headers).json()
    assert [r["clip_id"] for r in rows] == ["clip-000", "clip-001"]


def test_import_refuses_to_change_a_rated_clip(
    tmp_path: Path, engine: Any, write_manifest: Any
) -> None:
    from app.models import Participant, utcnow
    from app.models import ResponseRow as Response

    manifest = write_manifest(tmp_path / "m", 2)
    with Session(engine) as session:
        import_manifest(session, manifest)
        session.add(
            Participant(
                id="p1",
                token_hash="x",
                completion_code="C",
                platform="api",
                seed=1,
                created_at=utcnow(),
            )
        )
        session.add(
            Response(
                participant_id="p1",
                clip_id="clip-000",
                watched_s=2.0,
                created_at=utcnow(),
                **dict.fromkeys((*BEHAVIOR_KEYS, *ATTENTION_KEYS), 0),
            )
        )
        session.commit()
    _edit(manifest, lambda d: d["clips"][0]["features"].update(v_avg=99.0))
    with Session(engine) as session:
        with pytest.raises(ManifestError, match="already has 1 responses"):
            import_manifest(session, manifest)
        assert session.get(Clip, "clip-000").features["v_avg"] != 99.0


def test_concurrent_imports_of_one_manifest_both_succeed(
    tmp_path: Path, engine: Any, write_manifest: Any
) -> None:
    # What several uvicorn workers do at start-up with TDBM_CLIPS_DIR.
    import threading
    from concurrent.futures import ThreadPoolExecutor

    manifest = write_manifest(tmp_path / "m", 5)
    barrier = threading.Barrier(4)

    def run(_: int) -> int:
        barrier.wait()
        with Session(engine) as session:
            return import_manifest(session, manifest).added

    with ThreadPoolExecutor(4) as pool:
        added = list(pool.map(run, range(4)))
    assert sorted(added) == [0, 0, 0, 5]
    with Session(engine) as session:
        assert len(session.scalars(select(Clip)).all()) == 5
