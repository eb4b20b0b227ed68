"""Features on real I-80 trajectories (shared/data/ngsim: Coifman & Li 2017, camera 6).

The file has 215,244 rows and 2,283 vehicles of one camera window, congested; its lateral
position, sizes and headway columns are zero (see that folder's README).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.features import (
    MissingLateralWarning,
    MissingLengthWarning,
    compute_features,
    frame_quantities,
)
from analysis.keys import FEATURE_KEYS
from analysis.kinematics import smoothed_kinematics, track_bounds
from analysis.readers import read_tracks
from analysis.readers.ngsim import FT

GOLDEN = Path(__file__).parent / "data" / "ngsim_i80_camera6_golden.csv"


@pytest.fixture(scope="module")
def i80(ngsim_csv):
    (tracks,) = read_tracks(ngsim_csv)
    return tracks


@pytest.fixture(scope="module")
def i80_features(i80):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingLateralWarning)
        warnings.simplefilter("ignore", MissingLengthWarning)
        return compute_features(i80).set_index("vehicle_id")


@pytest.fixture(scope="module")
def raw(ngsim_csv):
    return pd.read_csv(ngsim_csv)


def test_ngsim_every_vehicle_gets_features(i80, i80_features):
    assert len(i80_features) == i80.n_vehicles == 2283
    for key in ("v_avg", "v_nei", "j_p"):
        assert i80_features[key].notna().all(), key
    assert (i80_features["n_frames"] >= 6).all()


def test_ngsim_zero_lateral_column_gives_nan_with_warning(i80):
    assert not i80.has_lateral
    with (
        pytest.warns(MissingLateralWarning, match="lateral position is constant"),
        pytest.warns(MissingLengthWarning),
    ):
        table = compute_features(i80)
    assert table["j_l"].isna().all() and table["s_center"].isna().all()


def test_ngsim_zero_lengths_warn_and_flag_every_row(i80):
    """The file's lengths are 0: gaps are front to front, and the output says so."""
    assert not i80.has_size
    with (
        pytest.warns(MissingLengthWarning, match="2283 of 2283 vehicles have no length"),
        warnings.catch_warnings(),
    ):
        warnings.simplefilter("ignore", MissingLateralWarning)
        table = compute_features(i80)
    assert table["lengths_missing"].all()


def test_ngsim_leader_from_positions_matches_preceding(i80):
    """Where the file's Preceding vehicle is present in the same frame, we find the same one."""
    d = i80.data
    vid, frame, pre = (d[c].to_numpy() for c in ("vehicle_id", "frame", "preceding"))
    index = pd.MultiIndex.from_arrays([vid, frame])
    present = (pre != 0) & (index.get_indexer(pd.MultiIndex.from_arrays([pre, frame])) >= 0)
    leader = frame_quantities(i80).leader
    ours = np.where(leader >= 0, vid[np.maximum(leader, 0)], 0)
    agreement = float(np.mean(ours[present] == pre[present]))
    print(f"leader agreement: {agreement:.4%} of {present.sum()} rows")
    assert present.sum() == 156_382
    assert agreement >= 0.99


def test_ngsim_mean_speed_matches_recorded(i80_features, raw):
    recorded = raw.groupby("Vehicle_ID")["v_Vel"].mean() * FT
    ours = i80_features["v_avg"]
    recorded = recorded.reindex(ours.index)
    close = (ours - recorded).abs() <= np.maximum(0.02 * recorded, 0.2)
    print(f"v_avg within 2% or 0.2 m/s of mean v_Vel: {close.mean():.2%}")
    assert close.mean() >= 0.99


def test_ngsim_smoothed_jerk_is_plausible_where_raw_is_not(i80, i80_features):
    """Bound: smoothed |jerk| ≤ 3 m/s³ for 99% of rows and every vehicle's j_p ≤ 5 m/s³.

    Comfortable driving stays within about 2 m/s³ and hard manoeuvres reach about 10 m/s³;
    raw third differences of these positions exceed 10 m/s³ in more than 1% of rows.
    """
    jx = smoothed_kinematics(i80)["jx"].to_numpy()
    assert np.nanpercentile(np.abs(jx), 99) <= 3.0
    assert i80_features["j_p"].max() <= 5.0
    x = i80.data["x"].to_numpy()
    starts, ends = track_bounds(i80.data["vehicle_id"].to_numpy())
    raw_jerk = np.concatenate(
        [np.diff(x[s:e], 3) * i80.fps**3 for s, e in zip(starts, ends, strict=True)]
    )
    assert np.percentile(np.abs(raw_jerk), 99) > 10.0


def test_ngsim_golden_vehicles(i80_features, raw):
    """Five vehicles checked by hand; see the comments for how each number was checked.

    13: a lane change (4 → 5); 60: typical, lane 2; 64: no leader in the window, fast HOV lane;
    2369: the longest track (330 frames); 5507: the shortest (6 frames, the filter's smallest
    window). Values were also checked against the loop reference in ``bench/`` on the whole
    file (largest relative difference 1.9e-10).
    """
    golden = pd.read_csv(GOLDEN).set_index("vehicle_id")
    ours = i80_features.loc[golden.index]
    for key in (
        *FEATURE_KEYS,
        "lane_changes",
        "n_frames",
        "n_front",
        "n_back",
        "n_left",
        "n_right",
        "n_nei",
    ):
        np.testing.assert_allclose(
            ours[key].to_numpy(float),
            golden[key].to_numpy(float),
            rtol=1e-9,
            atol=1e-12,
            err_msg=key,
        )
    assert ours.loc[13, "lane_changes"] == 1
    assert set(raw.loc[raw["Vehicle_ID"] == 13, "Lane_ID"]) == {4, 5}
    assert np.isnan(ours.loc[64, "v_front"]) and ours.loc[64, "n_front"] == 0
    # By hand from the file: s_front of vehicle 60 is the mean spacing to its Preceding
    # vehicle (lengths are zero in this file, so gap = spacing), over the frames it has one.
    r = raw[raw["Vehicle_ID"] == 60]
    lead = raw.set_index(["Vehicle_ID", "Frame_ID"])["Local_Y"]
    spacing = (
        lead.reindex(list(zip(r["Preceding"], r["Frame_ID"], strict=True))).to_numpy()
        - r["Local_Y"].to_numpy()
    ) * FT
    assert ours.loc[60, "n_front"] == np.isfinite(spacing).sum()
    assert ours.loc[60, "s_front"] == pytest.approx(np.nanmean(spacing), rel=1e-12)
