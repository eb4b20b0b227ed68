"""A short closed-loop episode in SUMO per policy, and its rendered clip (needs the sim extra)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

from analysis.navigation.closed_loop import (
    EpisodeConfig,
    run_episode,
    summarise,
    summary_markdown,
)

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module", autouse=True)
def _need_libsumo() -> None:
    if importlib.util.find_spec("libsumo") is None:
        if os.environ.get("CI"):
            pytest.fail("libsumo is required in CI (the `sim` extra)")
        pytest.skip("libsumo is not installed (the `sim` extra)")


@pytest.fixture(scope="module")
def tailgater_episodes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    work = tmp_path_factory.mktemp("sumo")
    out = {}
    for policy in ("autonovi", "tdbm"):
        cfg = EpisodeConfig(
            situation="b",
            policy=policy,
            seed=2,
            duration_s=8.0,
            warmup_s=30.0,
            scores="by-type",
            record=policy == "tdbm",
        )
        out[policy] = run_episode(cfg, workdir=work)
    return out


def test_tailgater_arises_and_only_tdbm_gives_way(tailgater_episodes) -> None:  # type: ignore[no-untyped-def]
    auto, tdbm = tailgater_episodes["autonovi"], tailgater_episodes["tdbm"]
    for res in (auto, tdbm):
        m = res.metrics
        assert m["collisions"] == 0
        assert 20.0 < m["mean_speed_mps"] < 31.0
        assert m["min_gap_high_risk_m"] > 0  # the tailgater was in the ego's lane ...
        assert m["min_gap_high_risk_m"] < 12.0  # ... and close: the situation arose
    # AutonoVi ignores who is behind: the tailgater stays within d_t the whole episode
    assert auto.metrics["time_near_high_risk_s"] == pytest.approx(8.0, abs=0.11)
    assert auto.metrics["lane_changes"] == 0
    # TDBM gives way: it changes lane and spends less time near the risky driver
    assert tdbm.metrics["lane_changes"] >= 1
    assert tdbm.metrics["time_near_high_risk_s"] < auto.metrics["time_near_high_risk_s"] - 2.0


def test_summary_table_has_one_row_per_situation_and_policy(tailgater_episodes) -> None:  # type: ignore[no-untyped-def]
    import pandas as pd

    rows = [
        {"situation": "b", "policy": p, "seed": 2, **r.metrics}
        for p, r in tailgater_episodes.items()
    ]
    summary = summarise(pd.DataFrame(rows))
    assert list(summary["policy"]) == ["autonovi", "tdbm"]
    md = summary_markdown(summary)
    assert md.count("\n| b |") == 2


def test_episode_clip_is_h264_with_one_frame_per_step(tailgater_episodes, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import av

    from renderer.costmap import render_episode_clip

    res = tailgater_episodes["tdbm"]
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
