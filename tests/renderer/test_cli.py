"""`tdbm render` as a user runs it: clips, the printed spread, and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis.keys import FEATURE_KEYS
from app.cli import cli


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, ["render", *args])
    return result.exit_code, result.output


def test_render_writes_clips_and_prints_the_spread(traffic_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "clips"
    args = [str(traffic_file), "--out", str(out), "--n", "2", "--seconds", "2"]
    args += ["--size", "160x96", "--workers", "1", "--seed", "3"]
    code, text = run(*args)
    assert code == 0, text
    assert "2 clip(s) chosen from" in text
    assert "v_avg:" in text and "bins" in text
    assert "2 rendered, 0 already present" in text
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["clips"]) == 2
    assert manifest["renderer"]["settings"]["seed"] == 3
    code, text = run(*args)
    assert code == 0 and "0 rendered, 2 already present" in text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--size", "960by540"], "--size must be WIDTHxHEIGHT"),
        (["--size", "961x540"], "even"),
        (["--select", "best"], "--select"),
        (["--select", "ids:999999"], "999999"),
        (["--seconds", "2.05"], "whole number"),
        (["--workers", "0"], "--workers"),
        (["--format", "csv"], "format"),
    ],
)
def test_bad_options_give_one_line_errors(
    traffic_file: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    code, text = run(str(traffic_file), "--out", str(tmp_path), "--seconds", "2", *args)
    assert code == 2
    assert "Traceback" not in text
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], text


def test_bad_input_files_are_named(tmp_path: Path) -> None:
    missing = tmp_path / "nope.txt"
    code, text = run(str(missing), "--out", str(tmp_path / "o"))
    assert code == 2 and "nope.txt" in text and "Traceback" not in text
    garbage = tmp_path / "garbage.txt"
    garbage.write_text("1 2 3 four\n")
    code, text = run(str(garbage), "--out", str(tmp_path / "o"))
    assert code == 2 and "garbage.txt" in text and "Traceback" not in text
    assert not (tmp_path / "o" / "manifest.json").exists()


def test_manifest_features_equal_tdbm_features_on_the_same_window(
    traffic_file: Path, tmp_path: Path
) -> None:
    # Vehicle 1 is inside the section from frame 0, so its first 3 s clip window is the
    # first 3 s tumbling window of `tdbm features --window 3`.
    out = tmp_path / "clips"
    code, text = run(
        str(traffic_file),
        "--out",
        str(out),
        "--select",
        "ids:1",
        "--seconds",
        "3",
        "--size",
        "160x96",
        "--workers",
        "1",
    )
    assert code == 0, text
    (clip,) = json.loads((out / "manifest.json").read_text())["clips"]
    assert (clip["start_frame"], clip["end_frame"]) == (0, 29)
    table_path = tmp_path / "features.csv"
    result = CliRunner().invoke(
        cli, ["features", str(traffic_file), "--window", "3", "--out", str(table_path)]
    )
    assert result.exit_code == 0, result.output
    table = pd.read_csv(table_path)
    row = table[(table["vehicle_id"] == 1) & (table["start_frame"] == 0)].iloc[0]
    assert row["end_frame"] == 29
    for key in FEATURE_KEYS:
        if pd.isna(row[key]):
            assert clip["features"][key] is None, key
        else:
            assert clip["features"][key] == pytest.approx(row[key], rel=1e-9, abs=1e-9), key


def test_output_folder_that_is_a_file_is_one_line(traffic_file: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "clips"
    blocker.write_text("not a folder")
    code, text = run(str(traffic_file), "--out", str(blocker), "--seconds", "2", "--n", "1")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert code == 2 and "Traceback" not in text
    assert len(lines) == 1 and lines[0].startswith("error:") and "clips" in lines[0], text
