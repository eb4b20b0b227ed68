"""``tdbm demo``'s steps on the committed sample traffic, without the printing.

:func:`sample_features` writes the features of every vehicle and summarises them per driver
type, :func:`render_sample_clips` renders the demo's clips, and :func:`rate_and_refit` has
simulated participants take the running survey and refits the model. The command prints what
they return and serves. pandas, the renderer and httpx load inside the functions, so importing
this module costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from analysis.errors import DependencyError

if TYPE_CHECKING:
    import pandas as pd

    from analysis.tracks import Tracks

__all__ = [
    "SUMMARY_KEYS",
    "FeatureSummary",
    "Ratings",
    "rate_and_refit",
    "render_sample_clips",
    "sample_features",
]

#: The features the demo summarises per driver type.
SUMMARY_KEYS = ("v_avg", "v_nei", "s_front", "j_l", "s_center")


@dataclass(frozen=True)
class FeatureSummary:
    """The features file written, and the medians of :data:`SUMMARY_KEYS` per driver type
    over each vehicle's first 10 s."""

    path: Path
    medians: pd.DataFrame


@dataclass(frozen=True)
class Ratings:
    """What the simulated participants stored, and the fit made from it."""

    participants: int
    responses: int
    fit_id: str
    fit_responses: int
    #: share of the variance the first principal component explains
    pc1: float


def sample_features(tracks: Tracks, out_dir: Path) -> FeatureSummary:
    """The 10 s window features of every vehicle of ``tracks`` (the committed sample traffic,
    whose driver types are known), written to ``out_dir/features.csv``."""
    from analysis.features import compute_features
    from analysis.simulation import SAMPLE_TRAFFIC_TYPES, read_driver_types

    table = compute_features(tracks, window_s=10.0)
    path = out_dir / "features.csv"
    table.to_csv(path, index=False)
    types = read_driver_types(SAMPLE_TRAFFIC_TYPES)[["vehicle_id", "driver_type"]]
    first = table.sort_values("start_frame").groupby("vehicle_id").head(1)
    summary = first.merge(types, on="vehicle_id").groupby("driver_type")[list(SUMMARY_KEYS)]
    return FeatureSummary(path=path, medians=summary.median())


def render_sample_clips(
    tracks: Tracks, out_dir: Path, *, n: int, workers: int | None
) -> tuple[Path, Path]:
    """``n`` diverse 15 s clips of ``tracks`` into ``out_dir/clips``; that folder and the
    manifest's path."""
    from renderer.clips import ClipsSettings, render_clips

    clips_dir = out_dir / "clips"
    settings = ClipsSettings.of(n=n, seconds=15.0, workers=workers, seed=0)
    return clips_dir, render_clips([tracks], clips_dir, settings)


def rate_and_refit(url: str, *, token: str, raters: int) -> Ratings:
    """Once the server at ``url`` answers, ``raters`` simulated participants take the survey
    and the model is refitted (``POST /api/v1/fits``).

    Raises :class:`~analysis.errors.DependencyError` when the server does not come up or
    refuses the raters or the refit.
    """
    import httpx

    from app.services.liveness import wait_until_up
    from app.services.simulate import RaterSimulationError, simulate_raters

    if not wait_until_up(url, timeout_s=120.0):
        raise DependencyError("the server did not come up; no simulated raters")
    try:
        report = simulate_raters(url, raters, admin_token=token, noise=0.7, seed=0)
    except RaterSimulationError as exc:
        raise DependencyError(f"simulated raters refused: {exc}") from exc
    reply = httpx.post(
        f"{url}/api/v1/fits", headers={"Authorization": f"Bearer {token}"}, timeout=120.0
    )
    if reply.status_code != 201:
        raise DependencyError(f"refit refused ({reply.status_code}): {reply.text}")
    fit = reply.json()
    return Ratings(
        participants=report.participants,
        responses=report.responses,
        fit_id=fit["id"],
        fit_responses=fit["n_responses"],
        pc1=fit["pca"]["explained_variance_ratio"][0],
    )
