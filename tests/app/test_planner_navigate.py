"""``tdbm navigate``: tables written from real SUMO episodes; bad options are one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from app.cli import cli


def test_bad_options_are_one_line_errors(tmp_path: Path) -> None:
    r = CliRunner().invoke(cli, ["navigate", "--situation", "x", "--out", "/tmp/unused"])
    assert r.exit_code == 2
    assert (
        "--situation must be a, b, c, d, e, a-scripted, b-scripted, c-scripted, d-scripted, "
        "stress or all" in r.output
    )
    r = CliRunner().invoke(cli, ["navigate", "--policy", "tdbm", "--out", "/tmp/unused"])
    assert r.exit_code == 2 and "--policy must be autonovi, tdbm-blind" in r.output
    bad = tmp_path / "fit.json"
    bad.write_text("{not json")
    r = CliRunner().invoke(cli, ["navigate", "--model", str(bad), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "cannot read a fit JSON" in r.output
    # tuning on held-out seeds is refused
    r = CliRunner().invoke(cli, ["navigate", "--tune", "--seeds", "2", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "training seeds below 1000" in r.output


@pytest.mark.sumo
@pytest.mark.usefixtures("need_libsumo")
def test_navigate_writes_episodes_summary_and_markdown(tmp_path: Path) -> None:
    out = tmp_path / "nav"
    args = [
        "navigate", "--situation", "a-scripted", "--policy", "autonovi,tdbm-blind", "--seeds", "2",
        "--seed-offset", "1000", "--duration", "3", "--weights", "default", "--no-clips",
        "--workers", "2", "--bootstrap", "200", "--out", str(out),
    ]  # fmt: skip
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    episodes = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == 4  # 1 situation × 2 policies × 2 seeds
    assert list(episodes["policy"]) == ["autonovi"] * 2 + ["tdbm-blind"] * 2
    assert list(episodes["seed"]) == [1000, 1001, 1000, 1001]
    need = "collisions min_ttc_s tet3_high_risk_s tit3_high_risk_s2 exposure_high_risk_s"
    need += " time_within_dt_s mean_speed_mps lane_changes"
    assert set(need.split()) <= set(episodes.columns)
    summary = json.loads((out / "summary.json").read_text())
    cell = next(
        c for c in summary["cells"]
        if c["policy"] == "autonovi" and c["metric"] == "exposure_high_risk_s"
    )  # fmt: skip
    assert cell["n"] == 2
    assert cell["mean"] == pytest.approx(episodes["exposure_high_risk_s"][:2].mean())
    assert any(p["reference"] == "autonovi" for p in summary["paired"])
    md = (out / "summary.md").read_text()
    assert "| autonovi | 2 |" in md and "| tdbm-blind | 2 |" in md
    # a second run finds every episode done and rewrites the same rows
    before = (out / "episodes.csv").read_bytes()
    assert CliRunner().invoke(cli, args).exit_code == 0
    assert (out / "episodes.csv").read_bytes() == before


@pytest.mark.sumo
@pytest.mark.usefixtures("need_libsumo")
def test_navigate_measures_identification_in_the_blind_policys_episodes(tmp_path: Path) -> None:
    out = tmp_path / "nav"
    args = [
        "navigate", "--situation", "b", "--policy", "autonovi,tdbm-blind", "--seeds", "2",
        "--seed-offset", "1000", "--duration", "11", "--weights", "default", "--no-clips",
        "--workers", "1", "--bootstrap", "100", "--out", str(out),
    ]  # fmt: skip
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    rows = pd.read_csv(out / "episodes_identification.csv", dtype={"situation": str})
    # only the blind policy identifies; every 5 s of control, each history length
    assert set(rows["policy"]) == {"tdbm-blind"}
    assert set(rows["seed"]) == {1000, 1001}
    # 11 s of control scored at its steps 0, 50 and 100: three times per episode
    assert rows.groupby("seed")["t_s"].nunique().tolist() == [3, 3]
    # the placed tailgater is labelled high-risk from its type, the ambient careful cars not
    assert rows.loc[rows["vehicle"] == "risky", "high_risk"].all()
    assert not rows.loc[rows["vehicle"].str.startswith("f_careful"), "high_risk"].any()
    summary = json.loads((out / "summary.json").read_text())
    by_h = summary["identification"]["b"]["auc_by_history_s"]
    assert {"1", "2", "5", "10", "15"} <= set(by_h)
    for h, entry in by_h.items():
        n = int((rows["history_s"] == float(h)).sum())
        assert entry["n_rows"] == n and entry["n_clusters"] == 2
