"""Summary and paired statistics of a synthetic episodes.csv, checkable by hand (no SUMO)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.navigation.closed_loop.report import summary_markdown
from analysis.navigation.closed_loop.runner import read_episodes
from analysis.navigation.closed_loop.stats import (
    bootstrap_mean,
    bootstrap_paired,
    summarise,
    targets,
)


def _episodes(tmp_path: Path) -> pd.DataFrame:
    """Situation b, 8 seeds. exposure: autonovi 20 + seed, blind 10 + seed, online 4 + seed
    for even seeds and 6 + seed for odd ones, oracle 2 + seed; speeds 28 except online 27."""
    rows = []
    for seed in range(8):
        for policy, e, v in (
            ("autonovi", 20.0 + seed, 28.0),
            ("tdbm-blind", 10.0 + seed, 28.0),
            ("tdbm-online", (4.0 if seed % 2 == 0 else 6.0) + seed, 27.0),
            ("tdbm-oracle", 2.0 + seed, 28.0),
        ):
            rows.append({"situation": "b", "policy": policy, "seed": seed,
                         "exposure_high_risk_s": e, "exposure_all_s": 2.0 * e,
                         "collisions": 0.0, "collisions_ego_at_fault": 0.0,
                         "mean_speed_mps": v, "config_key": "k"})  # fmt: skip
    path = tmp_path / "episodes.csv"
    pd.DataFrame(rows).sample(frac=1.0, random_state=1).to_csv(path, index=False)  # any order
    return read_episodes(path)


def test_means_intervals_and_paired_differences(tmp_path: Path) -> None:
    s = summarise(_episodes(tmp_path), n_boot=4000, seed=3)
    cell = {(c["policy"], c["metric"]): c for c in s["cells"]}
    # hand means: seeds 0..7 average 3.5
    assert cell[("autonovi", "exposure_high_risk_s")]["mean"] == pytest.approx(23.5)
    assert cell[("tdbm-blind", "exposure_high_risk_s")]["mean"] == pytest.approx(13.5)
    assert cell[("tdbm-online", "exposure_high_risk_s")]["mean"] == pytest.approx(8.5)
    assert cell[("tdbm-oracle", "exposure_high_risk_s")]["mean"] == pytest.approx(5.5)
    for c in s["cells"]:
        assert c["n"] == 8
        assert c["ci_low"] <= c["mean"] <= c["ci_high"]
    # the spread of 20 + seed over 8 seeds: the interval is wide but well inside [20, 27]
    a = cell[("autonovi", "exposure_high_risk_s")]
    assert 20.0 < a["ci_low"] < 23.5 < a["ci_high"] < 27.0
    pair = {(c["policy"], c["reference"], c["metric"]): c for c in s["paired"]}
    # online - autonovi: -16 or -14 per seed -> mean -15, always negative, interval excludes 0
    d = pair[("tdbm-online", "autonovi", "exposure_high_risk_s")]
    assert d["diff"] == pytest.approx(-15.0)
    assert d["diff_low"] >= -16.0 and d["diff_high"] <= -14.0 and d["diff_high"] < 0
    assert d["rel"] == pytest.approx(8.5 / 23.5 - 1.0)
    # blind - autonovi: exactly -10 in every seed -> a degenerate interval at -10
    b = pair[("tdbm-blind", "autonovi", "exposure_high_risk_s")]
    assert (b["diff"], b["diff_low"], b["diff_high"]) == pytest.approx((-10.0, -10.0, -10.0))
    # online - blind: -6 or -4 -> mean -5
    assert pair[("tdbm-online", "tdbm-blind", "exposure_high_risk_s")]["diff"] == pytest.approx(-5)
    # recovery vs autonovi: (23.5 - 8.5) / (23.5 - 5.5) = 15 / 18
    rec = {r["reference"]: r for r in s["oracle_recovery"]}
    assert rec["autonovi"]["recovery"] == pytest.approx(15 / 18)
    assert rec["tdbm-blind"]["recovery"] == pytest.approx(5 / 8)
    assert rec["autonovi"]["ci_low"] <= 15 / 18 <= rec["autonovi"]["ci_high"]
    # every policy exposed in every seed
    assert all(e["seeds_exposed"] == 8 for e in s["exposed"])


def test_targets_say_met_or_not_with_the_numbers(tmp_path: Path) -> None:
    s = summarise(_episodes(tmp_path), n_boot=1000, seed=0)
    s["identification"] = {
        "b": {"auc_by_history_s": {"5": {"auc": 0.84, "low": 0.8, "high": 0.88}}}
    }
    t = {(x["situation"], x["target"]): x for x in targets(s)}
    auc = t[("b", "online AUC >= 0.85 at 5 s of history")]
    assert not auc["met"] and auc["value"] == 0.84 and auc["ci"] == [0.8, 0.88]
    vs_auto = t[("b", "exposure -50% vs autonovi, CI excludes 0")]
    assert vs_auto["met"] and vs_auto["value"] == pytest.approx(8.5 / 23.5 - 1)
    assert vs_auto["applies"]  # the oracle halves AutonoVi's exposure: 5.5 against 23.5
    vs_blind = t[("b", "exposure -50% vs tdbm-blind, CI excludes 0")]
    assert not vs_blind["met"]  # -37 %: not half
    assert vs_blind["applies"]  # the oracle gets there: 5.5 against 13.5 is -59 %
    assert t[("b", "0 ego-at-fault collisions")]["met"]
    speed = t[("b", "mean speed loss <= 5% vs autonovi")]
    assert speed["met"] and speed["value"] == pytest.approx(27 / 28 - 1)
    assert t[("b", "recovers >= 70% of oracle's reduction vs autonovi")]["met"]  # 83 %
    assert not t[("b", "recovers >= 70% of oracle's reduction vs tdbm-blind")]["met"]  # 62 %
    assert t[("b", "recovers >= 70% of oracle's reduction vs tdbm-blind")]["applies"]
    # exposure_all_s is twice the high-risk exposure here: online - blind = 2 x (-5) = -10
    everyone = t[("b", "exposure_all_s no worse than tdbm-blind")]
    assert everyone["met"] and everyone["value"] == pytest.approx(-10.0)
    md = summary_markdown(s)
    assert "| b | tdbm-online − tdbm-blind |" in md and "NOT met" in md
    # where the oracle does not halve the reference either, the target does not apply
    for c in s["paired"]:
        if (c["policy"], c["reference"], c["metric"]) == (
            "tdbm-oracle",
            "tdbm-blind",
            "exposure_high_risk_s",
        ):
            c["rel"] = -0.4
    t = {(x["situation"], x["target"]): x for x in targets(s)}
    assert not t[("b", "exposure -50% vs tdbm-blind, CI excludes 0")]["applies"]
    assert "does not apply" in summary_markdown(s)
    # where the oracle does not lower the exposure there is no reduction to recover
    s["oracle_recovery"][0]["recovery"] = float("nan")
    rec = [x for x in targets(s) if x["target"].startswith("recovers")]
    assert not rec[0]["met"] and not rec[0]["applies"]
    assert "**Paired differences of exposure_all_s**" in md
    assert "| b | 0.84 [0.80, 0.88] |" in md  # the identification table


def test_summary_is_reproducible_and_order_free(tmp_path: Path) -> None:
    ep = _episodes(tmp_path)
    one = summarise(ep, n_boot=500, seed=7)
    two = summarise(ep.iloc[::-1].reset_index(drop=True), n_boot=500, seed=7)
    assert one == two


def test_bootstrap_helpers() -> None:
    rng = np.random.default_rng(0)
    m, lo, hi = bootstrap_mean(np.array([1.0, 2.0, 3.0, 4.0]), n_boot=2000, rng=rng)
    assert m == 2.5 and 1.0 <= lo < 2.5 < hi <= 4.0
    assert np.isnan(bootstrap_mean(np.array([]), n_boot=10, rng=rng)[0])
    r = bootstrap_paired(np.array([1.0, 1.0]), np.array([0.0, 0.0]), n_boot=10, rng=rng)
    assert r["diff"] == 1.0 and np.isnan(r["rel"])  # reference mean 0: no relative change
    with pytest.raises(ValueError, match="same shape"):
        bootstrap_paired(np.zeros(2), np.zeros(3), n_boot=10, rng=rng)
    with pytest.raises(ValueError, match="lack column"):
        summarise(pd.DataFrame({"policy": ["a"]}))


def test_a_results_folder_keeps_to_one_model(tmp_path: Path) -> None:
    """Rows are resumed by config_key, which holds no model: the folder's stamp refuses a
    run of another model that would mix its online, oracle and identification rows."""
    from dataclasses import replace

    from analysis.errors import InputError
    from analysis.mapping import LinearMap, paper_2018
    from analysis.navigation.closed_loop.runner import fit_digest, stamp_model

    one = paper_2018()
    other = replace(one, s_tdbm=LinearMap(("v_avg",), ("s_tdbm",), np.array([[-1.0, 0.0]])))
    assert fit_digest(one) == fit_digest(paper_2018()) != fit_digest(other)
    stamp_model(tmp_path, one, "paper-2018", ["tdbm-online"])
    assert (tmp_path / "model.json").exists()
    stamp_model(tmp_path, paper_2018(), "paper-2018", ["tdbm-online"])  # the same model: fine
    stamp_model(tmp_path, other, "other.json", ["autonovi"])  # AutonoVi's rows use no model
    with pytest.raises(InputError, match=r"another model \('paper-2018'.*use a new --out"):
        stamp_model(tmp_path, other, "other.json", ["autonovi", "tdbm-blind"])
