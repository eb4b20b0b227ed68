"""Feature tables of track files: every vehicle's (or window's) TDBM features, written once.

What ``tdbm features`` does, without the printing: :func:`write_feature_table` computes the
table in this process (:func:`features_table`) or as Dask tasks
(:func:`features_table_on_cluster`) and writes it (:func:`write_table`, which ``tdbm score``
uses too). Warnings about the data go to a ``warn`` callback. pandas and the feature code load
inside the functions, so importing this module costs nothing.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from analysis.errors import InputError
from analysis.keys import DEFAULT_FEATURE_SET, FEATURE_SETS

if TYPE_CHECKING:
    import pandas as pd

    from analysis.features import FeatureParams

__all__ = [
    "FeatureTable",
    "features_table",
    "features_table_on_cluster",
    "write_feature_table",
    "write_table",
]

#: Receives one warning about the data, without the ``warning:`` prefix.
Warn = Callable[[str], None]


@dataclass(frozen=True)
class FeatureTable:
    """A written feature table: its file and its number of rows."""

    out: Path
    rows: int


def _ignore(message: str) -> None:
    """The default ``warn``: warnings about the data go nowhere."""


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


def _warn_missing(
    warn: Warn, source: str, *, has_lateral: bool, n_missing: int, n_vehicles: int
) -> None:
    """Say when a site has no lateral positions, or vehicles without a length."""
    from analysis.features import missing_lateral_message, missing_length_message

    if not has_lateral:
        warn(missing_lateral_message(source))
    if n_missing:
        warn(missing_length_message(source, n_missing, n_vehicles))


def features_table(
    paths: list[Path],
    *,
    format: str = "auto",  # noqa: A002
    window_s: float | None = None,
    params: FeatureParams | None = None,
    feature_set: str = DEFAULT_FEATURE_SET,
    warn: Warn = _ignore,
    iterate: Callable[[list[Path]], Iterable[Path]] = iter,
) -> pd.DataFrame:
    """Features of every site of every file, in this process. ``iterate`` wraps the loop over
    the files (a progress bar, say)."""
    from analysis.features import (
        MissingLateralWarning,
        MissingLengthWarning,
        compute_features,
        vehicles_without_length,
    )
    from analysis.readers import read_tracks

    results = []
    for path in iterate(paths):
        for tracks in read_tracks(path, format=format):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MissingLateralWarning)
                warnings.simplefilter("ignore", MissingLengthWarning)
                table = compute_features(
                    tracks, params=params, window_s=window_s, feature_set=feature_set
                )
            n_missing, n_vehicles = vehicles_without_length(tracks)
            _warn_missing(
                warn, tracks.source, has_lateral=tracks.has_lateral, n_missing=n_missing,
                n_vehicles=n_vehicles,
            )  # fmt: skip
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
    warn: Warn = _ignore,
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
        _warn_missing(
            warn, site.source, has_lateral=site.has_lateral, n_missing=site.n_without_length,
            n_vehicles=site.n_vehicles,
        )  # fmt: skip
        results.append((by_name[site.source], site.table))
    return _combine(results, len(paths))


def write_table(table: pd.DataFrame, out: Path) -> None:
    """Write ``.parquet`` or else CSV atomically, so a failed run leaves no partial file."""
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        if out.suffix == ".parquet":
            table.to_parquet(tmp, index=False)
        else:
            table.to_csv(tmp, index=False)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)


def write_feature_table(
    paths: list[Path],
    *,
    out: Path,
    format: str,  # noqa: A002
    window_s: float | None,
    params: FeatureParams,
    feature_set: str,
    scheduler: str | None,
    partition_s: float,
    warn: Warn = _ignore,
    iterate: Callable[[list[Path]], Iterable[Path]] = iter,
) -> FeatureTable:
    """Compute the features of ``paths`` (here, or on ``scheduler``) and write them to ``out``."""
    if window_s is not None and not window_s > 0:
        raise InputError(f"--window must be > 0 seconds; got {window_s}")
    if feature_set not in FEATURE_SETS:
        raise InputError(
            f"--feature-set must be one of {' | '.join(FEATURE_SETS)}; got {feature_set!r}"
        )
    if scheduler is None:
        table = features_table(
            paths, format=format, window_s=window_s, params=params, feature_set=feature_set,
            warn=warn, iterate=iterate,
        )  # fmt: skip
    else:
        table = features_table_on_cluster(
            paths, scheduler=scheduler, format=format, window_s=window_s, params=params,
            partition_s=partition_s, feature_set=feature_set, warn=warn,
        )  # fmt: skip
    write_table(table, out)
    return FeatureTable(out=out, rows=len(table))
