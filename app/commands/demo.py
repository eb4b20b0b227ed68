"""``tdbm demo``: the main job on the embedded default data, from a fresh clone.

1. the ten features of every vehicle of the committed SUMO sample traffic
   (``analysis/data/sample_traffic.txt.gz``), summarised per driver type;
2. a dozen clips of diverse drivers rendered from it (finished clips are skipped on a rerun);
3. the survey: the SQLite database migrated, the clips imported, the server started on
   127.0.0.1:8000 with the admin token and survey link printed.

``--no-serve`` stops after step 2 and the database migration (for scripted checks).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Annotated

import pandas as pd
import typer

from analysis.features import compute_features
from analysis.readers import read_tracks
from analysis.simulation import SAMPLE_TRAFFIC, SAMPLE_TRAFFIC_TYPES, read_driver_types
from app.commands.common import cli_errors

__all__ = ["register"]

SUMMARY_KEYS = ("v_avg", "v_nei", "s_front", "j_l", "s_center")


def _features(out_dir: Path) -> pd.DataFrame:
    (tracks,) = read_tracks(SAMPLE_TRAFFIC)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the sample has lateral positions: no warning expected
        table = compute_features(tracks, window_s=10.0)
    path = out_dir / "features.csv"
    table.to_csv(path, index=False)
    types = read_driver_types(SAMPLE_TRAFFIC_TYPES)[["vehicle_id", "driver_type"]]
    first = table.sort_values("start_frame").groupby("vehicle_id").head(1)
    summary = first.merge(types, on="vehicle_id").groupby("driver_type")[list(SUMMARY_KEYS)]
    typer.echo(f"features of {tracks.n_vehicles} vehicles ({len(tracks):,} rows) -> {path}")
    typer.echo("median over each vehicle's first 10 s, per driver type:")
    typer.echo(summary.median().round(2).to_string())
    return table


def _render(out_dir: Path, n: int, workers: int | None) -> Path:
    from renderer.clips import render_clips

    clips_dir = out_dir / "clips"
    tracks = read_tracks(SAMPLE_TRAFFIC)
    manifest = render_clips(tracks, clips_dir, n=n, seconds=15.0, workers=workers, seed=0)
    typer.echo(f"{n} clips -> {clips_dir} (manifest {manifest.name})")
    return clips_dir


def register(cli: typer.Typer) -> None:
    @cli.command("demo")
    def demo(
        out: Annotated[Path, typer.Option(help="Folder for the demo's outputs.")] = Path(
            "demo_out"
        ),
        clips: Annotated[int, typer.Option(help="Clips to render.")] = 12,
        workers: Annotated[int | None, typer.Option(help="Render processes.")] = None,
        serve: Annotated[bool, typer.Option(help="Start the survey server at the end.")] = True,
        host: Annotated[str, typer.Option(help="Server address.")] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="Server port.")] = 8000,
    ) -> None:
        """Run everything on the embedded sample traffic: features, clips, survey server."""
        from app.commands.survey import serve_demo

        with cli_errors():
            out.mkdir(parents=True, exist_ok=True)
            _features(out)
            clips_dir = _render(out, clips, workers)
        if serve:
            serve_demo(clips_dir, host=host, port=port)
        else:
            from app.db import upgrade
            from app.settings import get_settings

            upgrade(get_settings().database_url)
            typer.echo("database migrated; not serving (--no-serve)")
