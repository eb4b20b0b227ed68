"""``tdbm features``: the TDBM features of every vehicle (or window) of track files."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from analysis.errors import InputError
from analysis.keys import DEFAULT_FEATURE_SET, FEATURE_SETS
from app.commands.common import cli_errors, fail, progress, warn

__all__ = ["commands", "features", "parse_lane_centres"]

commands = typer.Typer()


def parse_lane_centres(text: str | None) -> tuple[tuple[int, float], ...] | None:
    """``"1:1.85,2:5.55"`` → ((1, 1.85), (2, 5.55)); None stays None."""
    if not text:
        return None
    pairs = []
    for item in text.split(","):
        lane, _, y = item.partition(":")  # without the colon y is "", not a number
        try:
            pairs.append((int(lane), float(y)))
        except ValueError:
            raise InputError(f"--lane-centres: {item!r} is not LANE:METRES (e.g. 1:1.85)") from None
    return tuple(pairs)


@commands.command("features")
def features(
    tracks: Annotated[list[Path], typer.Argument(help="Track files (NGSIM, highD, SUMO FCD).")],
    out: Annotated[Path, typer.Option("--out", help="Output table: .parquet or .csv.")],
    format: Annotated[str, typer.Option(help="auto | ngsim | highd | sumo | risee")] = "auto",  # noqa: A002
    feature_set: Annotated[
        str,
        typer.Option(
            help=f"Named feature set: {' | '.join(FEATURE_SETS)} (the paper's ten, or the "
            "ten plus headway, TTC, acceleration, rate and closest-approach features)."
        ),
    ] = DEFAULT_FEATURE_SET,
    window: Annotated[
        float | None,
        typer.Option(
            help="Tumbling windows of this many seconds (complete windows only) "
            "instead of whole tracks."
        ),
    ] = None,
    k_s: Annotated[float, typer.Option(help="Lane-change persistence k [s].")] = 2.0,
    tau_s: Annotated[float, typer.Option(help="Look-back τ of s_center [s].")] = 1.0,
    mu_m: Annotated[float, typer.Option(help="Off-centre weight μ of s_center [m].")] = 0.1,
    r_adj_m: Annotated[float, typer.Option(help="Reach of v_left/v_right [m].")] = 50.0,
    r_nei_m: Annotated[float, typer.Option(help="Radius of v_nei [m].")] = 1609.0,
    d_min_m: Annotated[float, typer.Option(help="Distance floor of v_nei [m].")] = 1.0,
    smooth_window_s: Annotated[
        float, typer.Option(help="Savitzky–Golay window for derivatives [s].")
    ] = 1.5,
    max_gap_s: Annotated[
        float,
        typer.Option(
            help="Gaps in a track up to this many seconds are interpolated for the "
            "derivative filter only; longer gaps split the track [s]."
        ),
    ] = 0.5,
    lane_centres: Annotated[
        str | None,
        typer.Option(help="Lane-centre geometry LANE:METRES,... (default: median y per lane)."),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            help="Run as Dask tasks: 'local' (a LocalCluster) or a scheduler address "
            "(tcp://host:8786); the workers must see the files."
        ),
    ] = None,
    partition_s: Annotated[
        float, typer.Option(help="With --scheduler: seconds of each time partition.")
    ] = 60.0,
) -> None:
    """Compute the TDBM features (paper or extended set) per vehicle or window."""
    from analysis.features import FeatureParams
    from app.services.feature_tables import write_feature_table

    if out.suffix not in (".parquet", ".csv"):
        fail(f"--out {out}: expected a .parquet or .csv file name")
    with cli_errors():
        params = FeatureParams(
            k_s=k_s,
            tau_s=tau_s,
            mu_m=mu_m,
            r_adj_m=r_adj_m,
            r_nei_m=r_nei_m,
            d_min_m=d_min_m,
            smooth_window_s=smooth_window_s,
            max_gap_s=max_gap_s,
            lane_centres_m=parse_lane_centres(lane_centres),
        )
        written = write_feature_table(
            tracks, out=out, format=format, window_s=window, params=params,
            feature_set=feature_set, scheduler=scheduler, partition_s=partition_s,
            warn=warn, iterate=_bar,
        )  # fmt: skip
    typer.echo(f"wrote {written.rows} rows to {out}", err=True)


def _bar(paths: list[Path]) -> Iterator[Path]:
    return progress(paths, total=len(paths), description="features")
