"""``tdbm features``: the TDBM features of every vehicle (or window) of track files."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from analysis.keys import DEFAULT_FEATURE_SET, FEATURE_SETS
from app.commands.common import cli_errors, fail, progress

if TYPE_CHECKING:
    import pandas as pd

    from analysis.features import FeatureParams

__all__ = ["features_table", "features_table_on_cluster", "parse_lane_centres", "register"]


def parse_lane_centres(text: str | None) -> tuple[tuple[int, float], ...] | None:
    """``"1:1.85,2:5.55"`` → ((1, 1.85), (2, 5.55)); None stays None."""
    if not text:
        return None
    pairs = []
    for item in text.split(","):
        lane, sep, y = item.partition(":")
        try:
            if not sep:
                raise ValueError
            pairs.append((int(lane), float(y)))
        except ValueError:
            raise ValueError(f"--lane-centres: {item!r} is not LANE:METRES (e.g. 1:1.85)") from None
    return tuple(pairs)


def _combine(results: list[tuple[Path, pd.DataFrame]], n_paths: int) -> pd.DataFrame:
    """One table; ``source`` added for several files, ``location`` dropped when no site has one."""
    import pandas as pd

    frames = []
    for path, table in results:
        if n_paths > 1:
            table.insert(0, "source", path.name)
        frames.append(table)
    out = pd.concat(frames, ignore_index=True)
    if out["location"].isna().all():
        out = out.drop(columns="location")
    return out


def _lateral_warning(source: str) -> None:
    from analysis.features import missing_lateral_message

    typer.echo(f"warning: {missing_lateral_message(source)}", err=True)


def _length_warning(source: str, n_missing: int, n_vehicles: int) -> None:
    from analysis.features import missing_length_message

    if n_missing:
        typer.echo(f"warning: {missing_length_message(source, n_missing, n_vehicles)}", err=True)


def features_table(
    paths: list[Path],
    *,
    format: str = "auto",  # noqa: A002
    window_s: float | None = None,
    params: FeatureParams | None = None,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> pd.DataFrame:
    """Features of every site of every file, in this process."""
    from analysis.features import (
        MissingLateralWarning,
        MissingLengthWarning,
        compute_features,
        vehicles_without_length,
    )
    from analysis.readers import read_tracks

    results = []
    for path in progress(paths, total=len(paths), description="features"):
        for tracks in read_tracks(path, format=format):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MissingLateralWarning)
                warnings.simplefilter("ignore", MissingLengthWarning)
                table = compute_features(
                    tracks, params=params, window_s=window_s, feature_set=feature_set
                )
            if not tracks.has_lateral:
                _lateral_warning(tracks.source)
            _length_warning(tracks.source, *vehicles_without_length(tracks))
            results.append((path, table))
    return _combine(results, len(paths))


def features_table_on_cluster(
    paths: list[Path],
    *,
    scheduler: str,
    format: str = "auto",  # noqa: A002
    window_s: float | None = None,
    params: FeatureParams | None = None,
    partition_s: float = 60.0,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> pd.DataFrame:
    """The same table, computed as Dask tasks (``scheduler``: ``local`` or an address)."""
    from analysis.cluster import dask_client
    from analysis.scale import features_on_cluster

    with dask_client(scheduler) as client:
        sites = features_on_cluster(
            [str(p) for p in paths],
            client=client,
            format=format,
            params=params,
            window_s=window_s,
            partition_s=partition_s,
            feature_set=feature_set,
        )
    by_name = {str(p): p for p in paths}
    results = []
    for site in sites:
        if not site.has_lateral:
            _lateral_warning(site.source)
        _length_warning(site.source, site.n_without_length, site.n_vehicles)
        results.append((by_name[site.source], site.table))
    return _combine(results, len(paths))


def _write(table: pd.DataFrame, out: Path) -> None:
    """Write atomically, so a failed run leaves no partial file behind."""
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        if out.suffix == ".parquet":
            table.to_parquet(tmp, index=False)
        else:
            table.to_csv(tmp, index=False)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)


def register(cli: typer.Typer) -> None:
    @cli.command("features")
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
            if window is not None and not window > 0:
                raise ValueError(f"--window must be > 0 seconds; got {window}")
            if feature_set not in FEATURE_SETS:
                raise ValueError(
                    f"--feature-set must be one of {' | '.join(FEATURE_SETS)}; got {feature_set!r}"
                )
            if scheduler is None:
                table = features_table(
                    tracks, format=format, window_s=window, params=params, feature_set=feature_set
                )
            else:
                table = features_table_on_cluster(
                    tracks,
                    scheduler=scheduler,
                    format=format,
                    window_s=window,
                    params=params,
                    partition_s=partition_s,
                    feature_set=feature_set,
                )
            _write(table, out)
        typer.echo(f"wrote {len(table)} rows to {out}", err=True)
