"""``tdbm study simulate`` end to end: SUMO traffic, rendered clips, a real server process,
style-perceiving raters over HTTP and two refits; and its feature-selection rule by hand."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.services.study import RATE_TWINS, select_extended


def test_selection_takes_the_groups_best_alpha_and_drops_rate_twins() -> None:
    from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS

    values: dict[str, dict[str, float | None]] = {t: {} for t in (*BEHAVIOR_KEYS, *ATTENTION_KEYS)}
    values["aggressive"] |= {"v_avg": -0.5, "thw_min": -2.0, "v_nei": -0.9, "v_nei_rate": -0.8}
    values["timid"] |= {"thw_min": -0.7, "j_p": None, "s_center_rate": -0.6}
    values["far"] |= {"j_p": -0.2, "v_avg": -3.0}
    got = select_extended(values, threshold=-1.0)
    # order of the extended set; thw_min by timid's -0.7; v_nei_rate dropped (v_nei is in);
    # s_center_rate kept (its integral is not selected)
    assert got["behavior"] == ["v_nei", "v_avg", "thw_min", "s_center_rate"]
    assert got["attention"] == ["j_p"]
    assert set(RATE_TWINS) == {"v_nei_rate", "s_center_rate"}


@pytest.mark.sumo
def test_study_simulate_end_to_end(tmp_path: Path) -> None:
    pytest.importorskip("libsumo")
    from analysis.mapping import Fit
    from app.cli import cli

    out = tmp_path / "study"
    args = ["study", "simulate", "--out", str(out), "--minutes", "2", "--clips", "24"]
    args += ["--raters", "30", "--clips-per-participant", "12", "--attention-checks", "1"]
    args += ["--n-boot", "0", "--extended-threshold", "-1.0", "--workers", "2"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    study = json.loads((out / "study.json").read_text())
    assert study["responses"] == 30 * 12
    assert f"fit ids: paper={study['fits']['paper']['id']} extended=" in result.output

    with sqlite3.connect(out / "study.db") as db:
        (n_rows,) = db.execute("SELECT count(*) FROM responses").fetchone()
        (n_clips,) = db.execute("SELECT count(*) FROM clips").fetchone()
        (n_failed,) = db.execute(
            "SELECT count(DISTINCT participant_id) FROM responses "
            "WHERE check_value IS NOT NULL AND check_answer != check_value"
        ).fetchone()
        (n_fits,) = db.execute("SELECT count(*) FROM fits").fetchone()
    assert (n_rows, n_clips, n_fits) == (360, 24, 3)  # the probe and the two fits

    paper = json.loads((out / "fit_paper.json").read_text())
    extended = json.loads((out / "fit_extended.json").read_text())
    assert paper["feature_set"] == "paper" and extended["feature_set"] == "extended"
    # participants who failed the attention check are left out of both fits
    assert paper["n_responses"] == extended["n_responses"] == 360 - 12 * n_failed
    chosen = extended["behavior"]["features"]
    assert not any(RATE_TWINS.get(k) in chosen for k in chosen)
    for fit in (paper, extended):
        assert Fit.from_dict(fit).feature_set == fit["feature_set"]
        assert fit["simulator"]["sumo_release"] == study["simulator"]["sumo_release"]
    # identification on the study's own clips: the high-risk targets counted from the manifest
    # and the types table, and the extended fit ranks them above the others
    from analysis.simulation import read_driver_types
    from analysis.simulation.drivers import HIGH_RISK_TYPES

    kinds = read_driver_types(out / "traffic.types.csv").set_index("vehicle_id")["driver_type"]
    clips = json.loads((out / "clips" / "manifest.json").read_text())["clips"]
    n_high = sum(kinds[int(c["vehicle_id"])] in HIGH_RISK_TYPES for c in clips)
    ident = study["fits"]["extended"]["identification"]
    assert (ident["clips"], ident["high_risk_clips"]) == (24, n_high)
    assert 0 < n_high < 24
    assert ident["clip_auc"] > 0.5


@pytest.mark.sumo
@pytest.mark.slow
def test_one_seed_gives_the_same_study_and_the_same_fits(tmp_path: Path) -> None:
    pytest.importorskip("libsumo")
    from app.cli import cli
    from app.services.participants import seeded_identity

    def run(name: str) -> tuple[dict[str, object], list[tuple[object, ...]]]:
        out = tmp_path / name
        args = ["study", "simulate", "--out", str(out), "--minutes", "2", "--clips", "24"]
        args += ["--raters", "20", "--clips-per-participant", "8", "--seed", "5"]
        args += ["--n-boot", "20", "--extended-threshold", "-1.0", "--workers", "2"]
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == 0, result.output
        fits = {}
        for name_ in ("fit_paper.json", "fit_extended.json"):
            fit = json.loads((out / name_).read_text())
            fit.pop("created_at")
            fits[name_] = fit
        with sqlite3.connect(out / "study.db") as db:
            rows = db.execute(
                "SELECT r.participant_id, r.clip_id, r.aggressive, r.far, p.seed "
                "FROM responses r JOIN participants p ON p.id = r.participant_id ORDER BY r.id"
            ).fetchall()
        return fits, rows

    fits_1, rows_1 = run("first")
    fits_2, rows_2 = run("second")
    assert rows_1 == rows_2
    assert fits_1 == fits_2
    # participant k's id and seed are the documented digest of (seed, k)
    first_ids = list(dict.fromkeys(r[0] for r in rows_1))
    for k, pid in enumerate(first_ids[:3]):
        seed, expected_id = seeded_identity(5, k)
        assert pid == expected_id
        assert next(r[4] for r in rows_1 if r[0] == pid) == seed
