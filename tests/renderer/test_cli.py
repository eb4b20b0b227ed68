"""`tdbm render` as a user runs it: clips, the printed spread, and one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from clipfactory import decode, red_mask
from typer.testing import CliRunner

from analysis.features import compute_features
from analysis.keys import FEATURE_KEYS
from analysis.readers import read_tracks
from app.cli import cli
from renderer.road import road_from_tracks
from renderer.select import STRATIFY_KEYS, candidate_windows


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, ["render", *args])
    return result.exit_code, result.output


SPREAD_LINE = re.compile(
    r"^  (?P<key>\w+): (?P<covered>\d+)/(?P<bins>\d+) quantile bins; "
    r"candidates (?P<cmin>\S+)\.\.(?P<cmax>\S+), chosen (?P<hmin>\S+)\.\.(?P<hmax>\S+)$"
)


def test_render_prints_the_spread_it_achieved(traffic_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "clips"
    args = [str(traffic_file), "--out", str(out), "--n", "3", "--seconds", "2"]
    args += ["--size", "160x96", "--workers", "1", "--seed", "3"]
    code, text = run(*args)
    assert code == 0, text
    lines = text.splitlines()
    # The candidates, recomputed here by the documented rule (every W/3 per vehicle, whole
    # inside the section), and the features of the chosen clips from the manifest.
    (tracks,) = read_tracks(traffic_file)
    candidates = candidate_windows(tracks, road_from_tracks(tracks), seconds=2.0, stride_s=2 / 3)
    features = compute_features(tracks, windows=candidates)
    manifest = json.loads((out / "manifest.json").read_text())
    chosen = pd.DataFrame([c["features"] for c in manifest["clips"]], dtype=float)
    assert lines[0] == f"3 clip(s) chosen from {len(candidates)} candidate windows"
    printed = {m["key"]: m for m in map(SPREAD_LINE.match, lines) if m}
    assert set(printed) == set(STRATIFY_KEYS)
    for key, m in printed.items():
        # Printed to 3 significant digits.
        assert m["cmin"] == f"{features[key].min():.3g}", key
        assert m["cmax"] == f"{features[key].max():.3g}", key
        assert m["hmin"] == f"{chosen[key].min():.3g}", key
        assert m["hmax"] == f"{chosen[key].max():.3g}", key
        # N = 3 picks: tercile bins of the candidates' values; covered = bins holding a pick.
        values = features[key].dropna().to_numpy()
        inner = np.quantile(values, [1 / 3, 2 / 3])
        cand_bins = set(np.digitize(values, inner).tolist())
        got = chosen[key].dropna().to_numpy()
        assert int(m["bins"]) == len(cand_bins), key
        assert int(m["covered"]) == len(set(np.digitize(got, inner).tolist()) & cand_bins), key
    assert lines[-1].startswith("3 rendered, 0 already present -> ")
    assert len(manifest["clips"]) == 3 and manifest["renderer"]["settings"]["seed"] == 3
    code, text = run(*args)
    assert code == 0 and text.splitlines()[-1].startswith("0 rendered, 3 already present")


def test_px_per_m_sets_the_scale_of_every_clip(traffic_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "clips"
    code, text = run(
        str(traffic_file),
        "--out",
        str(out),
        "--select",
        "ids:4",
        "--seconds",
        "2",
        "--size",
        "320x180",
        "--workers",
        "1",
        "--px-per-m",
        "12.5",
    )
    assert code == 0, text
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["renderer"]["settings"]["px_per_m"] == 12.5
    (clip,) = manifest["clips"]
    # Vehicle 4 is a 12 m truck: 150 px long at 12.5 px/m, measured in the decoded frame.
    frame = decode(out / clip["video"])["frames"][0]
    cols = np.flatnonzero(red_mask(frame).any(axis=0))
    assert cols.max() - cols.min() + 1 == pytest.approx(12.0 * 12.5, abs=2)
    code, text = run(str(traffic_file), "--out", str(out), "--px-per-m", "-3")
    assert code == 2 and text.strip() == "error: --px-per-m must be > 0 pixels per metre; got -3"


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
