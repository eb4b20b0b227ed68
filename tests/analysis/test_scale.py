"""Features as Dask tasks equal the one-process features (DESIGN §9)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis.features import COUNT_COLUMNS, FeatureParams, compute_features
from analysis.keys import FEATURE_KEYS, feature_keys
from analysis.readers import read_tracks
from analysis.readers.ngsim import write_ngsim_txt
from analysis.scale import features_on_cluster, halo_seconds, time_partitions
from analysis.simulation import SAMPLE_TRAFFIC
from analysis.tracks import TrackDataError, from_frame
from app.cli import cli

distributed = pytest.importorskip("distributed")

COLUMNS = (*FEATURE_KEYS, "lane_changes", *COUNT_COLUMNS)


@pytest.fixture(scope="module")
def client():
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as c,
    ):
        yield c


def assert_same(a: pd.DataFrame, b: pd.DataFrame, columns: tuple[str, ...] = COLUMNS) -> None:
    assert list(a["vehicle_id"]) == list(b["vehicle_id"])
    assert list(a["start_frame"]) == list(b["start_frame"])
    for key in columns:
        np.testing.assert_allclose(
            a[key].to_numpy(float), b[key].to_numpy(float), rtol=1e-9, atol=1e-12, err_msg=key
        )


def test_time_partitions_cover_every_frame_once():
    frames = np.arange(17, 1234)
    parts = time_partitions(frames, fps=10.0, partition_s=30.0, halo_s=9.0)
    cores = np.concatenate([np.arange(lo, hi) for lo, hi, _, _ in parts])
    assert (np.sort(cores) == frames).all()
    assert all(hlo == lo - 90 and hhi == hi + 90 for lo, hi, hlo, hhi in parts)
    assert halo_seconds(FeatureParams()) == pytest.approx(3 * 2.0 + 2 * 1.5 + 1.0)


@pytest.mark.parametrize("window_s", [None, 10.0])
def test_features_on_cluster_equal_one_process(client, window_s):
    # 30 s partitions cut the 8-minute sample into 17, so many tracks cross partitions.
    (site,) = features_on_cluster(
        [SAMPLE_TRAFFIC], client=client, partition_s=30.0, window_s=window_s
    )
    (tracks,) = read_tracks(SAMPLE_TRAFFIC)
    assert site.has_lateral and site.source == str(SAMPLE_TRAFFIC)
    assert_same(site.table, compute_features(tracks, window_s=window_s))
    assert site.table["lane_changes"].sum() > 0  # lane changes near partition edges included


def test_features_on_cluster_equal_one_process_with_gaps_and_the_extended_set(client, tmp_path):
    # The sample with 3% of its rows dropped (short gaps, filled for the filter) and a 3 s hole
    # in every tenth vehicle (a long gap, which splits the track).
    (tracks,) = read_tracks(SAMPLE_TRAFFIC)
    d = tracks.data
    rng = np.random.default_rng(7)
    drop = rng.random(len(d)) < 0.03
    first = d.groupby("vehicle_id")["frame"].transform("min")
    holed = d["vehicle_id"].isin(d["vehicle_id"].unique()[::10])
    drop |= holed & (d["frame"] - first >= 50) & (d["frame"] - first < 80)
    path = tmp_path / "gapped.txt"
    write_ngsim_txt(from_frame(d[~drop], fps=tracks.fps, source="gapped"), path)
    (site,) = features_on_cluster(
        [path], client=client, partition_s=30.0, window_s=10.0, feature_set="extended"
    )
    (gapped,) = read_tracks(path)
    one = compute_features(gapped, window_s=10.0, feature_set="extended")
    columns = (*feature_keys("extended"), "lane_changes", *COUNT_COLUMNS, "lengths_missing")
    assert_same(site.table, one, columns)
    assert one["v_nei"].gt(0).any() and one["tet3"].gt(0).any()


def test_cli_features_with_scheduler_address(client, tmp_path):
    out_local, out_dask = tmp_path / "local.csv", tmp_path / "dask.csv"
    runner = CliRunner()
    result = runner.invoke(cli, ["features", str(SAMPLE_TRAFFIC), "--out", str(out_local)])
    assert result.exit_code == 0, result.stderr
    result = runner.invoke(
        cli,
        [
            "features",
            str(SAMPLE_TRAFFIC),
            "--out",
            str(out_dask),
            "--scheduler",
            client.scheduler.address,
            "--partition-s",
            "45",
        ],
    )
    assert result.exit_code == 0, result.stderr
    assert_same(pd.read_csv(out_dask), pd.read_csv(out_local))


def test_features_on_cluster_reports_bad_input(client, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    with pytest.raises(TrackDataError, match="line 1: 3 fields"):
        features_on_cluster([bad], client=client)
