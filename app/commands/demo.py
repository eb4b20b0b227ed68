"""``tdbm demo``: the main job on the embedded default data, from a fresh clone.

1. the ten features of every vehicle of the committed SUMO sample traffic
   (``analysis/data/sample_traffic.txt.gz``), summarised per driver type;
2. a dozen clips of diverse drivers rendered from it (finished clips are skipped on a rerun);
3. the survey: the demo's own SQLite database (``demo_out/demo.db``, so simulated answers never
   mix with a real study's) migrated, the clips imported, the server started on 127.0.0.1:8000
   (``--host``, ``--port``) with the admin token and survey link printed. The port is taken
   before step 1: when another program holds it the demo stops at once with one line, and the
   simulated raters of step 4 can never reach another program;
4. once the server answers, ``--raters`` simulated participants (default 20) take the survey
   over HTTP as a participant's page would, and the model is refitted (``POST /api/v1/fits``),
   so the dashboard opens with ratings and a fit. ``--raters 0`` leaves the study empty.

``--no-serve`` stops after step 2 and the database migration (for scripted checks).
"""

from __future__ import annotations

import os
import secrets
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from app.commands.common import cli_errors, listen_or_fail
from app.services.liveness import wait_until_up

if TYPE_CHECKING:
    import pandas as pd

    from analysis.tracks import Tracks

__all__ = ["commands", "demo"]

commands = typer.Typer()

SUMMARY_KEYS = ("v_avg", "v_nei", "s_front", "j_l", "s_center")


def _features(tracks: Tracks, out_dir: Path) -> pd.DataFrame:
    from analysis.features import compute_features
    from analysis.simulation import SAMPLE_TRAFFIC_TYPES, read_driver_types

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


def _render(tracks: Tracks, out_dir: Path, n: int, workers: int | None) -> Path:
    from renderer.clips import ClipsSettings, render_clips

    clips_dir = out_dir / "clips"
    settings = ClipsSettings.of(n=n, seconds=15.0, workers=workers, seed=0)
    manifest = render_clips([tracks], clips_dir, settings)
    typer.echo(f"{n} clips -> {clips_dir} (manifest {manifest.name})")
    return clips_dir


def _rate_and_fit(url: str, token: str, raters: int) -> None:
    """Simulated participants take the survey, then the model is refitted (runs in a thread)."""
    import httpx

    from app.services.simulate import RaterSimulationError, simulate_raters

    if not wait_until_up(url, timeout_s=120.0):
        typer.echo("demo: the server did not come up; no simulated raters", err=True)
        return
    try:
        report = simulate_raters(url, raters, admin_token=token, noise=0.7, seed=0)
    except RaterSimulationError as exc:
        typer.echo(f"demo: simulated raters refused: {exc}", err=True)
        return
    reply = httpx.post(
        f"{url}/api/v1/fits", headers={"Authorization": f"Bearer {token}"}, timeout=120.0
    )
    if reply.status_code != 201:
        typer.echo(f"demo: refit refused ({reply.status_code}): {reply.text}", err=True)
        return
    fit = reply.json()
    pc1 = fit["pca"]["explained_variance_ratio"][0]
    typer.echo(
        f"demo: {report.participants} simulated participants stored {report.responses} "
        f"responses; fit {fit['id']} on {fit['n_responses']} responses, PC1 explains "
        f"{pc1:.0%} (see the dashboard)"
    )


@commands.command("demo")
def demo(
    out: Annotated[Path, typer.Option(help="Folder for the demo's outputs.")] = Path("demo_out"),
    clips: Annotated[int, typer.Option(help="Clips to render.")] = 12,
    workers: Annotated[int | None, typer.Option(help="Render processes.")] = None,
    serve: Annotated[bool, typer.Option(help="Start the survey server at the end.")] = True,
    host: Annotated[str, typer.Option(help="Server address.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Server port.")] = 8000,
    raters: Annotated[
        int,
        typer.Option(min=0, help="Simulated participants who take the survey once it is up."),
    ] = 20,
) -> None:
    """Run everything on the embedded sample traffic: features, clips, survey server."""
    from analysis.readers import read_tracks
    from analysis.simulation import SAMPLE_TRAFFIC
    from app.commands.survey import serve_demo
    from app.db import upgrade
    from app.settings import get_settings

    # The port before anything else: a taken one is a one-line error now, not after the
    # rendering, and the simulated raters below can only ever reach this demo's server.
    sock = listen_or_fail(host, port) if serve else None
    try:
        with cli_errors():
            out.mkdir(parents=True, exist_ok=True)
            (tracks,) = read_tracks(SAMPLE_TRAFFIC)
            _features(tracks, out)
            clips_dir = _render(tracks, out, clips, workers)
        # The demo's own database and token, unless the environment names them.
        os.environ.setdefault("TDBM_DATABASE_URL", f"sqlite:///{(out / 'demo.db').resolve()}")
        os.environ.setdefault("TDBM_ADMIN_TOKEN", secrets.token_urlsafe(32))
        get_settings.cache_clear()
        if not serve:
            upgrade(get_settings().database_url)
            typer.echo("database migrated; not serving (--no-serve)")
            return
        if raters:
            url = f"http://{host}:{port}"
            token = os.environ["TDBM_ADMIN_TOKEN"]
            args = (url, token, raters)
            threading.Thread(target=_rate_and_fit, args=args, daemon=True).start()
        serve_demo(clips_dir, host=host, port=port, sock=sock)
    finally:
        if sock is not None:  # also when the rendering fails (serve_demo closes it too)
            sock.close()
