"""Feature extraction beyond one machine: Dask tasks partitioned by recording and time window.

Each file is read on a worker; each site is cut into time partitions of ``partition_s`` seconds;
each partition's per-frame quantities are computed on a worker from its frames plus a *halo* of
frames on both sides; and a last task per site assembles the partitions' core rows and aggregates
the windows. Only the feature tables come back to the client.

Why the halo makes a partition exact: every per-frame quantity depends on its own frame (leaders,
adjacent lanes, ``v_nei``), on ±half the smoothing window of the same track (derivatives), on the
last τ seconds (``s_center``'s look-back), and on lane-id runs within about 2k of the frame (the
k-second rule and the ±k mask). A halo of ``3k + 2·smoothing + τ`` seconds covers all of these,
and each site's lane centres are computed once and handed to every partition. A gap in a track
(filled up to ``max_gap_s`` for the filter, split beyond it) is seen the same way from inside a
partition: a core row's derivative reaches half a smoothing window plus one filled gap, well
inside the halo. The one case it
cannot see is a lane-id flicker lasting longer than the halo, which the k-second rule would not
call a flicker anyway. ``tests/analysis/test_scale.py`` checks equality with the one-process
result on the sample traffic.

Workers must be able to open the given paths (a shared file system, or run them on one host).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.features import (
    FeatureParams,
    FrameQuantities,
    aggregate,
    default_windows,
    frame_quantities,
    lane_centres,
    vehicles_without_length,
)
from analysis.keys import DEFAULT_FEATURE_SET, feature_keys
from analysis.readers import read_tracks
from analysis.tracks import Tracks

__all__ = ["SiteResult", "features_on_cluster", "halo_seconds", "time_partitions"]


@dataclasses.dataclass(frozen=True)
class SiteResult:
    """The feature table of one site, with what the client needs to report on it."""

    source: str
    location: str | None
    has_lateral: bool
    table: pd.DataFrame
    #: Vehicles without a recorded length, and all vehicles (for the missing-length warning).
    n_without_length: int = 0
    n_vehicles: int = 0


def halo_seconds(params: FeatureParams) -> float:
    """Frames each side of a partition that make its core rows exact [s] (module docstring)."""
    # A derivative reaches half a smoothing window into the filled layout, plus the gap being
    # filled: within the 2·smoothing term unless the gap rule is set wider than the filter.
    extra_gap = max(0.0, params.max_gap_s - params.smooth_window_s)
    return 3 * params.k_s + 2 * params.smooth_window_s + params.tau_s + extra_gap


def time_partitions(
    frames: np.ndarray, *, fps: float, partition_s: float, halo_s: float
) -> list[tuple[int, int, int, int]]:
    """``(core_lo, core_hi, halo_lo, halo_hi)`` frame ranges (half-open) covering ``frames``."""
    if not partition_s > 0:
        raise InputError(f"`partition_s` must be > 0; got {partition_s}")
    step = max(1, int(round(partition_s * fps)))
    halo = int(np.ceil(halo_s * fps))
    first, last = int(frames.min()), int(frames.max()) + 1
    return [
        (lo, min(lo + step, last), lo - halo, min(lo + step, last) + halo)
        for lo in range(first, last, step)
    ]


def _read(path: str, fmt: str) -> list[Tracks]:
    return read_tracks(path, format=fmt)


def _site(sites: list[Tracks], i: int) -> Tracks:
    return sites[i]


def _site_params(site: Tracks, params: FeatureParams) -> FeatureParams:
    """The site's lane centres fixed once, so every partition uses the same ones."""
    if params.lane_centres_m is not None:
        return params
    centres = lane_centres(site)
    return dataclasses.replace(
        params, lane_centres_m=tuple((int(k), float(v)) for k, v in centres.items())
    )


def _partitions(site: Tracks, partition_s: float, halo_s: float) -> list[tuple[int, int, int, int]]:
    return time_partitions(
        site.data["frame"].to_numpy(), fps=site.fps, partition_s=partition_s, halo_s=halo_s
    )


def _partition_quantities(
    site: Tracks, params: FeatureParams, bounds: tuple[int, int, int, int], feature_set: str
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-frame quantities of the core rows of one partition, by row of the whole site.

    Quantities a set does not use (None) are left out; a partition without gaps has no
    ``span``, which :func:`_assemble` fills with ones when another partition has gaps.
    """
    core_lo, core_hi, halo_lo, halo_hi = bounds
    frame = site.data["frame"].to_numpy()
    rows = np.flatnonzero((frame >= halo_lo) & (frame < halo_hi))
    part = dataclasses.replace(site, data=site.data.iloc[rows].reset_index(drop=True))
    q = frame_quantities(part, params, feature_set=feature_set)
    core = (part.data["frame"].to_numpy() >= core_lo) & (part.data["frame"].to_numpy() < core_hi)
    values = {
        f.name: getattr(q, f.name)[core]
        for f in dataclasses.fields(FrameQuantities)
        if getattr(q, f.name) is not None
    }
    leader = values["leader"]
    values["leader"] = np.where(leader >= 0, rows[np.maximum(leader, 0)], -1)
    return rows[core], values


def _assemble(
    site: Tracks,
    window_s: float | None,
    feature_set: str,
    parts: list[tuple[np.ndarray, dict[str, np.ndarray]]],
) -> SiteResult:
    n = len(site)
    arrays: dict[str, np.ndarray] = {}
    if any("span" in values for _, values in parts):
        arrays["span"] = np.ones(n, dtype=np.int64)
    for rows, values in parts:
        for name, v in values.items():
            if name not in arrays:
                arrays[name] = np.empty(n, dtype=v.dtype)
            arrays[name][rows] = v
    covered = np.zeros(n, dtype=bool)
    for rows, _ in parts:
        covered[rows] = True
    if not covered.all():
        raise RuntimeError(f"{site.source}: partitions left {int((~covered).sum())} rows out")
    q = FrameQuantities(**arrays)
    table = aggregate(site, q, default_windows(site, window_s), feature_set=feature_set)
    n_without_length, n_vehicles = vehicles_without_length(site)
    return SiteResult(
        source=site.source,
        location=site.location,
        has_lateral=site.has_lateral,
        table=table,
        n_without_length=n_without_length,
        n_vehicles=n_vehicles,
    )


def features_on_cluster(
    paths: Sequence[str | Path],
    *,
    client: object,
    format: str = "auto",  # noqa: A002
    params: FeatureParams | None = None,
    window_s: float | None = None,
    partition_s: float = 60.0,
    feature_set: str = DEFAULT_FEATURE_SET,
) -> list[SiteResult]:
    """Features of every site of every file, computed as Dask tasks on ``client``.

    Parameters
    ----------
    paths : sequence of path
        Track files, readable by the workers.
    client : distributed.Client
        A client of any scheduler (a ``LocalCluster`` on one machine).
    format, params, window_s, feature_set
        As :func:`analysis.readers.read_tracks` and :func:`analysis.features.compute_features`.
    partition_s : float, default 60
        Length of a time partition [s].

    Returns
    -------
    list of SiteResult
        In the order of ``paths`` and, within a file, of its sites; each table equals
        ``compute_features`` of that site.
    """
    params = params or FeatureParams()
    feature_keys(feature_set)  # an unknown name fails here, not on a worker
    halo_s = halo_seconds(params)
    submit, gather = client.submit, client.gather  # type: ignore[attr-defined]
    read = [submit(_read, str(p), format, pure=False) for p in paths]
    n_sites = gather([submit(len, r) for r in read])
    results = []
    for r, count in zip(read, n_sites, strict=True):
        for i in range(count):
            site = submit(_site, r, i)
            site_params = submit(_site_params, site, params)
            bounds = gather(submit(_partitions, site, partition_s, halo_s))
            parts = [
                submit(_partition_quantities, site, site_params, b, feature_set) for b in bounds
            ]
            results.append(submit(_assemble, site, window_s, feature_set, parts))
    return list(gather(results))
