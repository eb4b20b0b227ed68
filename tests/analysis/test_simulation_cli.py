"""The commands `tdbm simulate-traffic` and `tdbm traffic-figure`."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from analysis.readers import read_tracks
from analysis.simulation import SAMPLE_TRAFFIC, read_driver_types
from app.commands.traffic import commands


@pytest.fixture(scope="module")
def cli() -> typer.Typer:
    return commands


def test_simulate_traffic_rejects_a_bad_mix_without_running_sumo(cli: typer.Typer) -> None:
    result = CliRunner().invoke(cli, ["simulate-traffic", "--out", "x.txt", "--mix", "fast=1"])
    assert result.exit_code == 2
    assert "unknown driver type 'fast'" in result.output


def test_traffic_figure_from_the_committed_sample_is_byte_stable(
    cli: typer.Typer, tmp_path: Path
) -> None:
    pngs = []
    for name in ("a.png", "b.png"):
        result = CliRunner().invoke(cli, ["traffic-figure", "--out", str(tmp_path / name)])
        assert result.exit_code == 0, result.output
        assert "vehicles" in result.output
        pngs.append(hashlib.sha256((tmp_path / name).read_bytes()).hexdigest())
    assert pngs[0] == pngs[1]


def test_traffic_figure_names_a_missing_types_file(cli: typer.Typer, tmp_path: Path) -> None:
    lonely = tmp_path / "lonely.txt.gz"
    lonely.write_bytes(SAMPLE_TRAFFIC.read_bytes())
    result = CliRunner().invoke(cli, ["traffic-figure", str(lonely), "--out", "x.png"])
    assert result.exit_code == 1
    assert "lonely.types.csv" in result.output and "no such driver-types file" in result.output


@pytest.mark.sumo
def test_simulate_traffic_writes_tracks_and_types(cli: typer.Typer, tmp_path: Path) -> None:
    try:
        import libsumo  # noqa: F401
    except ImportError as err:
        if os.environ.get("CI"):
            pytest.fail(f"libsumo is required in CI: {err}")
        pytest.skip(f"libsumo not importable: {err}")
    out = tmp_path / "t.txt.gz"
    result = CliRunner().invoke(
        cli,
        ["simulate-traffic", "--out", str(out), "--minutes", "0.2", "--warmup-s", "20",
         "--lanes", "3", "--mix", "careful=1,weaving=1", "--seed", "1"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    (tracks,) = read_tracks(out)
    assert tracks.data["lane"].max() <= 3
    types = read_driver_types(tmp_path / "t.types.csv")
    assert set(types["driver_type"]) == {"careful", "weaving"}
    assert set(types["vehicle_id"]) == set(tracks.data["vehicle_id"])
