"""``tdbm navigate``: tables written from real SUMO episodes; bad options are one-line errors."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from app.cli import cli


def test_bad_situation_is_a_one_line_error() -> None:
    r = CliRunner().invoke(cli, ["navigate", "--situation", "x", "--out", "/tmp/unused"])
    assert r.exit_code == 2
    assert "--situation must be a, b, c or all" in r.output


@pytest.mark.sumo
def test_navigate_writes_episodes_summary_and_markdown(tmp_path: Path) -> None:
    if importlib.util.find_spec("libsumo") is None:
        if os.environ.get("CI"):
            pytest.fail("libsumo is required in CI (the `sim` extra)")
        pytest.skip("libsumo is not installed")
    out = tmp_path / "nav"
    r = CliRunner().invoke(
        cli,
        [
            "navigate",
            "--situation",
            "a",
            "--policy",
            "both",
            "--seeds",
            "2",
            "--duration",
            "3",
            "--scores",
            "by-type",
            "--no-clips",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    episodes = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == 4  # 1 situation × 2 seeds × 2 policies
    assert set(episodes["policy"]) == {"autonovi", "tdbm"}
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary["seeds"]) == [2, 2]
    md = (out / "summary.md").read_text()
    assert "| a | autonovi | 2 |" in md and "| a | tdbm | 2 |" in md
