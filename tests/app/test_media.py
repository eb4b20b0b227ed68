"""Clip videos: byte ranges (206), content type, cache headers, and no way out of the clip dir."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient


def test_video_whole_file_and_headers(
    client: TestClient, imported_clips: list[str], tmp_path: Path
) -> None:
    data = (tmp_path / "clips" / "clip-000.mp4").read_bytes()
    r = client.get("/media/clips/clip-000/video.mp4")
    assert r.status_code == 200 and r.content == data
    assert r.headers["content-type"] == "video/mp4"
    assert r.headers["accept-ranges"] == "bytes"
    assert r.headers["cache-control"] == "public, max-age=3600"
    assert "etag" in r.headers and "last-modified" in r.headers


def test_video_range_request_is_206_with_exact_bytes(
    client: TestClient, imported_clips: list[str], tmp_path: Path
) -> None:
    data = (tmp_path / "clips" / "clip-001.mp4").read_bytes()
    r = client.get("/media/clips/clip-001/video.mp4", headers={"Range": "bytes=10-19"})
    assert r.status_code == 206
    assert r.content == data[10:20]
    assert r.headers["content-range"] == f"bytes 10-19/{len(data)}"
    assert r.headers["content-length"] == "10"
    tail = client.get("/media/clips/clip-001/video.mp4", headers={"Range": "bytes=-5"})
    assert tail.status_code == 206 and tail.content == data[-5:]
    beyond = client.get(
        "/media/clips/clip-001/video.mp4", headers={"Range": f"bytes={len(data) + 10}-"}
    )
    assert beyond.status_code == 416


def test_poster_is_png(client: TestClient, imported_clips: list[str]) -> None:
    r = client.get("/media/clips/clip-002/poster.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert r.content.startswith(b"\x89PNG")


def test_media_cannot_escape(client: TestClient, imported_clips: list[str], tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("do not serve")
    for path in (
        "/media/clips/..%2Fsecret.txt/video.mp4",
        "/media/clips/%2e%2e/video.mp4",
        "/media/clips/../../secret.txt",
        "/media/clips/unknown/video.mp4",
        "/static/..%2F..%2Fpyproject.toml",
        "/static/../app/settings.py",
    ):
        r = client.get(path)
        assert r.status_code == 404, path
        assert b"do not serve" not in r.content


def test_static_assets_are_served(client: TestClient, **_: Any) -> None:
    r = client.get("/static/survey.css")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/css")
