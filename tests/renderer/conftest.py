"""Fixtures of the renderer tests: the hand-made traffic as a file, as the CLI reads it."""

from __future__ import annotations

from pathlib import Path

import pytest
from clipfactory import traffic  # tests/helpers, on pytest's pythonpath

from analysis.readers import read_tracks
from analysis.readers.ngsim import write_ngsim_txt
from analysis.tracks import Tracks


@pytest.fixture(scope="session")
def traffic_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The hand-made traffic written as an NGSIM .txt file (what `tdbm render` reads)."""
    path = tmp_path_factory.mktemp("traffic") / "handmade.txt"
    write_ngsim_txt(traffic(), path)
    return path


@pytest.fixture(scope="session")
def traffic_tracks(traffic_file: Path) -> Tracks:
    (tracks,) = read_tracks(traffic_file)
    return tracks
