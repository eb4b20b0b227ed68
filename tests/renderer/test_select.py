"""Candidate windows and the diverse choice: what it claims to cover, it covers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from clipfactory import traffic

from renderer.road import RoadSection, road_from_tracks
from renderer.select import (
    STRATIFY_KEYS,
    SelectionError,
    candidate_windows,
    select_diverse,
    select_ids,
    spread_table,
)


def feature_table(n: int = 300, seed: int = 1) -> pd.DataFrame:
    """Random candidate features, 3 windows per vehicle, some NaN s_front, a few lane changers."""
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({k: rng.lognormal(0.0, 1.0, n) for k in STRATIFY_KEYS})
    df.loc[rng.random(n) < 0.2, "s_front"] = np.nan  # no leader in those windows
    df["lane_changes"] = (rng.random(n) < 0.05).astype(int)
    df["vehicle_id"] = np.arange(n) // 3
    df["start_frame"] = (np.arange(n) % 3) * 50
    df["end_frame"] = df["start_frame"] + 149
    return df


def independent_bins(values: np.ndarray, n_bins: int) -> np.ndarray:
    """Quantile bin of each value, recomputed here with np.digitize (NaN -> -1)."""
    finite = values[np.isfinite(values)]
    edges = np.quantile(finite, np.linspace(0, 1, n_bins + 1))
    bins = np.clip(np.digitize(values, edges[1:-1], right=False), 0, n_bins - 1)
    return np.where(np.isfinite(values), bins, -1)


def test_diverse_choice_covers_every_quintile_of_every_key_and_a_lane_changer() -> None:
    cands = feature_table()
    sel = select_diverse(cands, 12, seed=0)
    chosen = sel.chosen
    assert len(chosen) == 12
    assert chosen["vehicle_id"].is_unique  # one window per target
    for key in STRATIFY_KEYS:
        claimed = sel.spread.set_index("key").loc[key]
        # Bins recomputed from the candidates' quintiles: all five hold a chosen window.
        cand_bins = independent_bins(cands[key].to_numpy(), 5)
        edges = np.quantile(cands[key].dropna(), np.linspace(0, 1, 6))
        got = np.clip(np.digitize(chosen[key].to_numpy(), edges[1:-1]), 0, 4)
        got = got[np.isfinite(chosen[key].to_numpy())]
        assert claimed["bins"] == len(set(cand_bins[cand_bins >= 0])) == 5
        assert claimed["covered"] == len(set(got)) == 5
    # Strata: a quarter lane changers (3 of 12), one each of fast, slow, close follower, weaver,
    # judged against thresholds recomputed here.
    table = sel.spread.set_index("key")
    assert table.loc["lane changer", "bins"] == 3
    assert (chosen["lane_changes"] > 0).sum() >= 3
    assert (chosen["v_avg"] >= cands["v_avg"].quantile(0.9)).any()
    assert (chosen["v_avg"] <= cands["v_avg"].quantile(0.1)).any()
    assert (chosen["s_front"] <= cands["s_front"].quantile(0.1)).any()
    assert (chosen["s_center"] >= cands["s_center"].quantile(0.9)).any()
    strata = sel.spread[sel.spread["kind"] == "stratum"]
    assert (strata["covered"] == strata["bins"]).all() and len(strata) == 5


def test_spread_reports_partial_coverage_honestly() -> None:
    cands = feature_table()
    sel = select_diverse(cands, 3, seed=0)  # 3 windows cannot cover more than 3 terciles each
    for row in sel.spread.to_dict("records"):
        if row["kind"] == "quantiles":
            values = sel.chosen[row["key"]].to_numpy()
            edges = np.quantile(cands[row["key"]].dropna(), np.linspace(0, 1, 4))
            got = np.clip(np.digitize(values[np.isfinite(values)], edges[1:-1]), 0, 2)
            assert row["bins"] == 3 and row["covered"] == len(set(got)) <= 3


def test_diverse_choice_is_deterministic_for_a_seed() -> None:
    cands = feature_table()
    a = select_diverse(cands, 12, seed=7).chosen
    b = select_diverse(cands, 12, seed=7).chosen
    pd.testing.assert_frame_equal(a, b)


def test_diverse_choice_covers_more_cells_than_the_first_n_vehicles() -> None:
    cands = feature_table()
    diverse = select_diverse(cands, 12, seed=0).spread
    first = cands.drop_duplicates("vehicle_id").iloc[:12]
    naive = spread_table(cands, first, n_bins=5)
    assert diverse["covered"].sum() == diverse["bins"].sum()  # everything coverable is
    assert naive["covered"].sum() < diverse["covered"].sum()


def test_candidate_windows_keep_the_target_whole_inside_the_section() -> None:
    tracks = traffic()
    road = road_from_tracks(tracks)
    cands = candidate_windows(tracks, road, seconds=3.0, stride_s=3.0)
    assert len(cands) > 0
    d = tracks.data.set_index(["vehicle_id", "frame"])
    for row in cands.sample(40, random_state=0).itertuples():
        # The window plus the sample after it are recorded and the body stays inside.
        frames = np.arange(row.start_frame, row.end_frame + 2)
        x = d.loc[[(row.vehicle_id, f) for f in frames], "x"].to_numpy()
        length = d.loc[(row.vehicle_id, row.start_frame), "length"]
        assert row.end_frame - row.start_frame + 1 == 30
        assert (x - length >= road.x_start).all() and (x <= road.x_end).all()
    # Non-overlapping per vehicle at stride = W.
    gaps = cands.groupby("vehicle_id")["start_frame"].diff().dropna()
    assert (gaps >= 30).all()


def test_no_candidate_when_the_section_is_shorter_than_the_window() -> None:
    tracks = traffic()
    road = RoadSection(lanes=3, lane_width=3.7, x_start=100.0, x_end=120.0)
    assert len(candidate_windows(tracks, road, seconds=3.0, stride_s=3.0)) == 0


def test_ids_selection_names_the_vehicles_it_cannot_show() -> None:
    cands = feature_table()
    got = select_ids(cands, [5, 2])
    assert list(got["vehicle_id"]) == [5, 2] and (got["start_frame"] == 0).all()
    with pytest.raises(SelectionError, match=r"\[999\]"):
        select_ids(cands, [5, 999])
