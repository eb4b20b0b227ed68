"""Fixtures shared by every test package: the shared data folder and a headless Chromium."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
NGSIM_CSV = SHARED / "data" / "ngsim" / "i80_0400-0415_camera6_coifman_li_2017.csv"

CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--autoplay-policy=no-user-gesture-required",
]


def _need(what: str, reason: str) -> None:
    """Skip locally when an external resource is absent; in CI its absence is a failure."""
    if os.environ.get("CI"):
        pytest.fail(f"{what} is required in CI: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` beside the checkout (DESIGN: tests read real data from there, never a copy)."""
    if not SHARED.is_dir():
        _need("../shared", f"{SHARED} is absent")
    return SHARED


@pytest.fixture(scope="session")
def risee_dir(shared_dir: Path) -> Path:
    """``../shared/data/risee`` (RISEE, Wu et al., ITSC 2025, CC BY 4.0): ratings, map, tracks."""
    folder = shared_dir / "data" / "risee"
    if not (folder / "map.xodr").is_file() or not (folder / "ratings.csv").is_file():
        _need("the shared RISEE data", f"{folder} lacks map.xodr or ratings.csv")
    return folder


@pytest.fixture(scope="session")
def ngsim_csv(shared_dir: Path) -> Path:
    if not NGSIM_CSV.is_file():
        _need("the shared NGSIM file", f"{NGSIM_CSV} is absent")
    return NGSIM_CSV


@pytest.fixture(scope="session")
def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        _need("Debian's chromium", "chromium is not installed (apt-get install chromium)")
    assert path is not None
    return path


@pytest.fixture(scope="session")
def browser(chromium_path: str) -> Iterator[object]:
    """A Playwright Chromium (Debian's binary via executable_path; nothing is downloaded)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
