"""The mapping on named feature sets, and predictions that name what they imputed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS, FEATURE_SETS
from analysis.mapping import Fit, FitParams, MappingError, fit_tdbm, paper_2018, predict
from app.cli import cli


def test_paper_2018_is_on_the_paper_set():
    fit = paper_2018()
    assert fit.feature_set == "paper"
    assert fit.to_dict()["feature_set"] == "paper"
    assert Fit.from_dict(fit.to_dict()).feature_set == "paper"
    legacy = {k: v for k, v in fit.to_dict().items() if k != "feature_set"}
    assert Fit.from_dict(legacy).feature_set == "paper"  # payloads before the sets existed


def test_prediction_names_the_imputed_features():
    fit = paper_2018()
    rows = pd.DataFrame(
        [
            {"s_center": 2.0, "v_nei": 30.0, "s_front": 15.0, "v_avg": 27.0, "j_l": 0.4},
            {"s_center": np.nan, "v_nei": 30.0, "s_front": np.nan, "v_avg": 27.0, "j_l": np.nan},
        ]
    )
    pred = predict(fit, rows)
    assert pred.imputed == ((), ("s_front", "j_l", "s_center"))
    # The imputed row is scored as if it had the fill values.
    filled = rows.iloc[[1]].copy()
    for k in ("s_center", "s_front", "j_l"):
        filled[k] = fit.scaling[k].fill
    assert pred.s_tdbm[1] == pytest.approx(predict(fit, filled).s_tdbm[0], rel=1e-12)
    assert predict(fit, filled).imputed == ((),)


def _responses_for(clips: pd.DataFrame, rule, n_participants: int = 40, seed: int = 0):
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n_participants):
        for clip_id in rng.choice(clips.index, 10, replace=False):
            risk = rule(clips.loc[clip_id]) + rng.normal(0, 0.5)
            signs = np.array([1, 1, 1, -1, -1, -1])
            b = np.clip(np.round(signs * risk), -3, 3).astype(int)
            a = np.clip(np.round(0.5 * risk + rng.normal(0, 0.5, 4)), -2, 2).astype(int)
            rows.append(
                {
                    "participant_id": f"p{p}",
                    "clip_id": clip_id,
                    **dict(zip(BEHAVIOR_KEYS, b, strict=True)),
                    **dict(zip(ATTENTION_KEYS, a, strict=True)),
                }
            )
    return pd.DataFrame(rows)


def test_fit_on_the_extended_set_finds_a_headway_rule():
    rng = np.random.default_rng(1)
    keys = FEATURE_SETS["extended"]
    clips = pd.DataFrame(rng.random((60, len(keys))) * 3, columns=list(keys))
    clips.index = [f"c{i}" for i in range(60)]
    responses = _responses_for(clips, lambda c: 2.0 * (1.5 - c["thw_min"]))
    fit = fit_tdbm(
        responses,
        clips.rename_axis("clip_id").reset_index(),
        FitParams(
            feature_set="extended",
            behavior_features=None,  # select by threshold on the Lasso values
            attention_features=None,
            behavior_threshold=-1.0,
            attention_threshold=-1.0,
            n_boot=0,
        ),
    )
    assert fit.feature_set == "extended"
    alpha = fit.lasso_log10_alpha["aggressive"]
    assert set(alpha) == set(keys)
    # thw_min enters the Lasso path first: the largest convergence value of all 23 features.
    assert max(alpha, key=lambda k: -np.inf if alpha[k] is None else alpha[k]) == "thw_min"
    assert "thw_min" in fit.behavior.features
    # Predictions read the extended features by name.
    assert predict(fit, clips.iloc[:3]).s_tdbm.shape == (3,)
    # The paper set's fit of the same data cannot see headway.
    paper_clips = clips.loc[:, list(FEATURE_KEYS)].rename_axis("clip_id").reset_index()
    paper = fit_tdbm(responses, paper_clips, FitParams(n_boot=0))
    assert paper.feature_set == "paper" and "thw_min" not in paper.scaling


def test_feature_lists_must_belong_to_the_set():
    with pytest.raises(MappingError, match="need feature_set 'extended'"):
        FitParams(behavior_features=("thw_min",))
    with pytest.raises(MappingError, match="feature_set must be one of"):
        FitParams(feature_set="all")
    assert (
        FitParams(feature_set="extended", behavior_features=("thw_min",)).feature_set == "extended"
    )


def test_score_cli_names_imputed_features(tmp_path):
    table = pd.DataFrame(
        {
            "vehicle_id": [1, 2],
            "start_frame": [0, 0],
            "end_frame": [149, 149],
            "s_center": [2.0, np.nan],
            "v_nei": [30.0, 30.0],
            "s_front": [15.0, 15.0],
            "v_avg": [27.0, 27.0],
            "j_l": [0.4, np.nan],
        }
    )
    src, out = tmp_path / "features.csv", tmp_path / "scores.csv"
    table.to_csv(src, index=False)
    result = CliRunner().invoke(cli, ["score", str(src), "--out", str(out)])
    assert result.exit_code == 0, result.output
    scores = pd.read_csv(out, keep_default_na=False)
    assert list(scores["imputed_features"]) == ["", "j_l;s_center"]
    assert "1 of 2 rows were scored with imputed features" in result.stderr
    assert "j_l (1), s_center (1)" in result.stderr
    want = predict(paper_2018(), table)
    np.testing.assert_allclose(scores["s_tdbm"].astype(float), want.s_tdbm, rtol=1e-12)
    # A table without the model's features is refused by name.
    table.drop(columns="v_avg").to_csv(src, index=False)
    result = CliRunner().invoke(cli, ["score", str(src), "--out", str(out)])
    assert result.exit_code == 2 and "lacks ['v_avg']" in result.stderr
