"""Fixtures shared by every test package: the shared data folder and three browser engines.

``browser``      (session) Playwright's Chromium on Debian's ``chromium``
``firefox``      (session) a Selenium WebDriver for Debian's ``firefox-esr`` (geckodriver)
``webkit``       a Selenium WebDriver for WebKitGTK's MiniBrowser (WebKitWebDriver), on a
                 private Xvfb display: one for the session, replaced when it stops answering
                 (a test that hit such an engine hang is rerun once; see
                 :func:`pytest_collection_modifyitems`)
``survey_clips`` (session) four real 2 s clips of the sample traffic, 960×540; their manifest
``engine_page``  parametrized over the three engines: ``engine_page(base_url) -> page``, a
                 fresh page with no cookies (a new participant), with the API of
                 ``tests/helpers/browsers.py``

Locally an engine that cannot start skips its tests; in CI (``CI`` set) that is a failure.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from browsers import (  # tests/helpers
    ENGINE_HANG,
    ENGINES,
    BrowserUnavailable,
    DriverKeeper,
    PlaywrightPage,
    SeleniumPage,
    VirtualDisplay,
    firefox_driver,
    running,
    webkit_driver,
)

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
def need_libsumo() -> None:
    """libsumo (the `sim` extra) importable: skipped locally without it, a failure in CI."""
    try:
        import libsumo  # noqa: F401
    except ImportError as err:
        _need("libsumo (the `sim` extra)", f"libsumo not importable: {err}")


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


@pytest.fixture(scope="session")
def firefox() -> Iterator[Any]:
    """Headless Firefox ESR through geckodriver (Selenium); media may autoplay."""
    with running("Firefox ESR and geckodriver", firefox_driver) as driver:
        yield driver


@pytest.fixture(scope="session")
def virtual_display() -> Iterator[VirtualDisplay]:
    try:
        display = VirtualDisplay()
    except BrowserUnavailable as exc:
        _need("Xvfb", str(exc))
    try:
        yield display
    finally:
        display.close()


@pytest.fixture(scope="session")
def webkit_keeper(virtual_display: VirtualDisplay) -> Iterator[DriverKeeper]:
    keeper = DriverKeeper("WebKitGTK's WebKitWebDriver", lambda: webkit_driver(virtual_display))
    try:
        yield keeper
    finally:
        keeper.close()


@pytest.fixture
def webkit(webkit_keeper: DriverKeeper) -> Any:
    """WebKitGTK's MiniBrowser through WebKitWebDriver (Selenium); media may autoplay. The
    session's driver, or a new one where it stopped answering."""
    return webkit_keeper.get()


def _runs_webkit(item: pytest.Item) -> bool:
    callspec = getattr(item, "callspec", None)
    params = callspec.params.values() if callspec is not None else ()
    return "webkit" in getattr(item, "fixturenames", ()) or "webkit" in params


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A WebKit test that failed because WebKitWebDriver stopped answering (:data:`ENGINE_HANG`,
    "Read timed out") runs once more, with a new driver (pytest-rerunfailures). WebKitGTK
    hangs so at times on an unchanged page and test (docs/survey.md, "Browsers"); any other
    failure, and every failure in the other engines, fails at once."""
    for item in items:
        if _runs_webkit(item):
            item.add_marker(pytest.mark.flaky(reruns=1, only_rerun=[ENGINE_HANG]))


@pytest.fixture(params=ENGINES)
def engine_page(
    request: pytest.FixtureRequest,
) -> Iterator[Callable[[str], PlaywrightPage | SeleniumPage]]:
    """``engine_page(base_url)``: a fresh page (no cookies) in the parametrized engine."""
    name = request.param
    if name == "chromium":
        chromium = request.getfixturevalue("browser")
        pages: list[PlaywrightPage] = []

        def new_chromium(base_url: str) -> PlaywrightPage:
            pages.append(PlaywrightPage(chromium))
            return pages[-1]

        yield new_chromium
        for page in pages:
            page.close()
        return
    driver = request.getfixturevalue(name)
    yield lambda base_url: SeleniumPage(driver, name).fresh(base_url)


#: Weaving and other drivers of the committed sample traffic, whole in view for 2 s.
SURVEY_CLIP_VEHICLES = (55, 59, 63, 65)


@pytest.fixture(scope="session")
def survey_clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four real 2 s clips of the sample traffic at the default 960×540 (renderer output:
    H.264, posters, manifest.json); returns the manifest's path."""
    from analysis.readers import read_tracks
    from renderer.clips import ClipsSettings, render_clips

    (tracks,) = read_tracks(REPO / "analysis" / "data" / "sample_traffic.txt.gz")
    ids = ",".join(str(v) for v in SURVEY_CLIP_VEHICLES)
    return render_clips(
        [tracks],
        tmp_path_factory.mktemp("survey_clips"),
        ClipsSettings.of(select=f"ids:{ids}", seconds=2.0, workers=1),
    )
