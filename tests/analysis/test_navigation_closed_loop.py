"""Short closed-loop episodes in real SUMO (needs the sim extra): tdbm-online with a model
fitted here by the repo's own fitting code, worker-count independence, and the clip."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from analysis.navigation.closed_loop import EpisodeConfig, run_episode
from analysis.navigation.closed_loop.runner import read_episodes, run_episodes
from analysis.simulation.release import sumo_release

pytestmark = [pytest.mark.sumo, pytest.mark.usefixtures("need_libsumo")]

#: Short episodes: a few seconds of simulated time each.
SHORT: dict[str, Any] = {"duration_s": 8.0, "warmup_s": 20.0, "preroll_s": 6.0}


@pytest.fixture(scope="module")
def style_fit():  # type: ignore[no-untyped-def]
    """A real fit (analysis.mapping.fit_tdbm, extended features) of simulated raters who
    perceive each sample-traffic clip's driver type: aggressive/weaving rated unsafe, careful
    and timid safe, with per-rater bias and noise. Not the oracle: the planner then scores
    each neighbour from its own online history through this model."""
    from analysis.features import compute_features
    from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, NEGATIVE_BEHAVIORS
    from analysis.mapping import FitParams, fit_tdbm
    from analysis.readers import read_tracks
    from analysis.simulation import SAMPLE_TRAFFIC, SAMPLE_TRAFFIC_TYPES, read_driver_types

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        feats = compute_features(
            read_tracks(SAMPLE_TRAFFIC)[0], window_s=15.0, feature_set="extended"
        )
    kinds = read_driver_types(SAMPLE_TRAFFIC_TYPES)[["vehicle_id", "driver_type"]]
    clips = feats.merge(kinds, on="vehicle_id")
    clips["clip_id"] = [
        f"v{v}-f{f}" for v, f in zip(clips.vehicle_id, clips.start_frame, strict=True)
    ]
    clips = clips.groupby("driver_type", group_keys=False).head(40).reset_index(drop=True)
    style = clips["driver_type"].map({"aggressive": 2.0, "weaving": 1.5, "careful": -1.0,
                                      "timid": -1.5}).to_numpy()  # fmt: skip
    rng = np.random.default_rng(11)
    rows = []
    for rater in range(40):
        bias = rng.normal(0.0, 0.3)
        for i in rng.choice(len(clips), size=40, replace=False):
            r = {"participant_id": f"r{rater}", "clip_id": clips.clip_id[i]}
            for k in BEHAVIOR_KEYS:
                sign = 1.0 if k in NEGATIVE_BEHAVIORS else -1.0
                r[k] = int(np.clip(np.rint(sign * style[i] + bias + rng.normal(0, 0.8)), -3, 3))
            for k in ATTENTION_KEYS:
                r[k] = int(np.clip(np.rint(0.6 * style[i] + rng.normal(0, 0.7)), -2, 2))
            rows.append(r)
    used = ("thw_lt1", "thw_mean", "v_avg", "acc_lat_rms", "s_center_rate")
    params = FitParams(
        feature_set="extended", behavior_features=used, attention_features=used, n_boot=0
    )
    return fit_tdbm(pd.DataFrame(rows), clips, params)


@pytest.fixture(scope="module")
def tailgater(style_fit):  # type: ignore[no-untyped-def]
    out = {}
    for policy in ("autonovi", "tdbm-online"):
        cfg = EpisodeConfig(
            situation="b-scripted", policy=policy, seed=2, record=policy == "tdbm-online", **SHORT
        )
        out[policy] = run_episode(cfg, fit=style_fit)
    return out


def test_online_scores_from_a_fitted_model_identify_the_tailgater(tailgater, style_fit) -> None:  # type: ignore[no-untyped-def]
    auto, online = tailgater["autonovi"], tailgater["tdbm-online"]
    for res in (auto, online):
        assert res.metrics["collisions"] == 0
        assert 20.0 < res.metrics["mean_speed_mps"] < 31.0
    # the situation arose: AutonoVi (default weights) keeps the tailgater on its bumper, at a
    # headway under 1 s, the whole episode
    assert auto.metrics["exposure_high_risk_s"] == pytest.approx(8.0, abs=0.11)
    assert auto.metrics["lane_changes"] == 0
    # the fitted model, applied to the tailgater's own online history (the road around the
    # ego is cleared, so it is the only neighbour in view), rates it clearly risky: risk weight
    # rho = 1 / (1 + exp(S)) above 0.9 (neutral scores give 0.5) in every recorded step,
    # while the same model rates the sample traffic's careful drivers safe (S > 0, rho < 0.5)
    from analysis.navigation.closed_loop import type_scores

    rho = [dict(zip(f.ids, f.risk, strict=True)).get("risky", np.nan) for f in online.frames]
    assert np.isfinite(rho).all() and min(rho) > 0.9
    assert (
        type_scores(style_fit)["careful"].s_tdbm > 0 > type_scores(style_fit)["aggressive"].s_tdbm
    )
    # ... so tdbm-online gives way and is exposed far less than AutonoVi
    assert online.metrics["lane_changes"] >= 1
    assert online.metrics["exposure_high_risk_s"] < auto.metrics["exposure_high_risk_s"] - 3.0


def test_results_do_not_depend_on_the_worker_count(style_fit, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    short = {**SHORT, "duration_s": 3.0}
    configs = [
        EpisodeConfig(situation="d", policy="tdbm-online", seed=5, **short),
        EpisodeConfig(situation="a", policy="autonovi", seed=6, **short),
    ]
    one = run_episodes(configs, fit=style_fit, workers=1, out_csv=tmp_path / "w1.csv")
    two = run_episodes(configs, fit=style_fit, workers=2, out_csv=tmp_path / "w2.csv")
    assert len(one) == 2
    assert list(one["situation"]) == ["a", "d"]  # sorted rows
    pd.testing.assert_frame_equal(one, two)
    assert (tmp_path / "w1.csv").read_bytes() == (tmp_path / "w2.csv").read_bytes()
    # resuming: nothing left to run, the same rows come back
    calls: list[object] = []
    again = run_episodes(configs, fit=style_fit, workers=1, out_csv=tmp_path / "w1.csv",
                         progress=calls.append)  # fmt: skip
    assert calls == []
    pd.testing.assert_frame_equal(again, read_episodes(tmp_path / "w1.csv"))
    # another setting is another config key: it is run, not mixed up with the stored rows
    longer = [replace(configs[0], duration_s=3.5)]
    run_episodes(longer, fit=style_fit, workers=1, out_csv=tmp_path / "w1.csv")
    assert len(read_episodes(tmp_path / "w1.csv")) == 3


def test_a_dask_cluster_writes_the_same_episodes_file(style_fit, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("distributed")
    short = {**SHORT, "duration_s": 3.0}
    configs = [
        EpisodeConfig(situation="d", policy="tdbm-online", seed=5, **short),
        EpisodeConfig(situation="a", policy="autonovi", seed=6, **short),
    ]
    here = run_episodes(configs, fit=style_fit, workers=1, out_csv=tmp_path / "here.csv")
    dask = run_episodes(configs, fit=style_fit, scheduler="local", out_csv=tmp_path / "dask.csv")
    pd.testing.assert_frame_equal(here, dask)
    assert (tmp_path / "here.csv").read_bytes() == (tmp_path / "dask.csv").read_bytes()
    assert set(dask["sumo_release"]) == {sumo_release()}


def test_episode_clip_is_h264_with_one_frame_per_step(tailgater, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import av

    from renderer.costmap import render_episode_clip

    res = tailgater["tdbm-online"]
    assert len(res.frames) == 80  # 8 s at 0.1 s
    path = render_episode_clip(res, tmp_path / "b.mp4")
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
    assert len(frames) == 80
    first = frames[0].astype(int)
    # the ego is drawn red at the camera anchor (35 % of the width, mid-height); its rear half
    # (the routes start at its centre and run forward)
    h, w, _ = first.shape
    patch = first[h // 2 - 3 : h // 2 + 3, int(w * 0.35) - 20 : int(w * 0.35) - 14]
    assert (patch[..., 2] > 150).all() and (patch[..., 1] < 90).all()
    # the cost map lights the road behind the ego, where the tailgater is
    behind = first[h // 2 - 10 : h // 2 + 10, int(w * 0.35) - 200 : int(w * 0.35) - 120]
    ahead = first[h // 2 - 10 : h // 2 + 10, w - 100 : w - 20]
    assert np.abs(behind - ahead).mean() > 10


@pytest.mark.parametrize(
    ("situation", "seed"), [("a-scripted", 1), ("c-scripted", 3), ("d-scripted", 3)]
)
def test_the_other_situations_expose_the_tuned_baseline(situation: str, seed: int) -> None:
    """Requirement 6 on one short episode each: with its tuned weights, AutonoVi's ego meets the
    scripted risky car (exposure > 0), so the situation measures something."""
    from analysis.navigation.closed_loop.tuning import load_tuned

    cfg = EpisodeConfig(
        situation=situation, policy="autonovi", seed=seed, weights=load_tuned()["autonovi"],
        **SHORT,
    )  # fmt: skip
    res = run_episode(cfg)
    assert res.metrics["exposure_high_risk_s"] > 0.0
    assert res.metrics["mean_speed_mps"] > 10.0


def test_oracle_scores_are_the_types_median_scores(style_fit) -> None:  # type: ignore[no-untyped-def]
    """tdbm-oracle gives the tailgater (type aggressive) exactly the risk weight of its type's
    median score, ρ = 1 / (1 + exp(S)), in every recorded step."""
    from analysis.navigation.closed_loop import type_scores

    cfg = EpisodeConfig(situation="b-scripted", policy="tdbm-oracle", seed=2, record=True, **SHORT)
    res = run_episode(cfg, fit=style_fit)
    rho = np.array([dict(zip(f.ids, f.risk, strict=True)).get("risky", np.nan) for f in res.frames])
    want = 1.0 / (1.0 + np.exp(type_scores(style_fit)["aggressive"].s_tdbm))
    assert np.isfinite(rho).all()
    np.testing.assert_allclose(rho, want, rtol=1e-12)


@pytest.mark.parametrize("seed", [90, 91, 92])
def test_stress_episode_survives(seed: int) -> None:
    """One episode of each attack of ``stress`` (seed mod 3: a leader braking to a stop at
    b_max, a cut-in at SUMO's minGap, a cut-out revealing a stopped car), AutonoVi with the
    committed weights: no collision, and the planner has the scene's cars in view."""
    from analysis.navigation.closed_loop.scene import stress_variant
    from analysis.navigation.closed_loop.tuning import load_tuned

    cfg = EpisodeConfig(situation="stress", policy="autonovi", seed=seed, record=True)
    res = run_episode(replace(cfg, weights=load_tuned()["autonovi"], duration_s=12.0))
    assert stress_variant(seed) == ("brake", "cut-in", "cut-out")[seed % 3]
    assert res.metrics["collisions"] == 0
    assert res.metrics["collisions_ego_at_fault"] == 0
    assert any("risky" in f.ids for f in res.frames)
    if stress_variant(seed) == "brake":  # the leader did stop
        speeds = [f.speed[f.ids.index("risky")] for f in res.frames if "risky" in f.ids]
        assert min(speeds) == pytest.approx(0.0, abs=0.05)
    if stress_variant(seed) == "cut-out":
        assert any("stopped" in f.ids for f in res.frames)


def test_the_oracle_knows_a_score_for_every_driver_type(style_fit) -> None:  # type: ignore[no-untyped-def]
    from analysis.navigation.closed_loop import type_scores
    from analysis.simulation import DRIVER_TYPES

    scores = type_scores(style_fit)
    assert set(scores) == set(DRIVER_TYPES)  # the behaviour types from the study-mix run
    assert all(np.isfinite(s.s_tdbm) for s in scores.values())
