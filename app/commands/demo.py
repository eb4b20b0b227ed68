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

if TYPE_CHECKING:
    from analysis.tracks import Tracks

__all__ = ["commands", "demo"]

commands = typer.Typer()


def _features(tracks: Tracks, out_dir: Path) -> None:
    from app.services.demo import sample_features

    done = sample_features(tracks, out_dir)
    typer.echo(f"features of {tracks.n_vehicles} vehicles ({len(tracks):,} rows) -> {done.path}")
    typer.echo("median over each vehicle's first 10 s, per driver type:")
    typer.echo(done.medians.round(2).to_string())


def _render(tracks: Tracks, out_dir: Path, n: int, workers: int | None) -> Path:
    from app.services.demo import render_sample_clips

    clips_dir, manifest = render_sample_clips(tracks, out_dir, n=n, workers=workers)
    typer.echo(f"{n} clips -> {clips_dir} (manifest {manifest.name})")
    return clips_dir


def _rate_and_fit(url: str, token: str, raters: int) -> None:
    """Simulated participants take the survey, then the model is refitted (runs in a thread)."""
    from analysis.errors import DependencyError
    from app.services.demo import rate_and_refit

    try:
        done = rate_and_refit(url, token=token, raters=raters)
    except DependencyError as exc:  # the server did not come up, or refused
        typer.echo(f"demo: {exc}", err=True)
        return
    typer.echo(
        f"demo: {done.participants} simulated participants stored {done.responses} "
        f"responses; fit {done.fit_id} on {done.fit_responses} responses, PC1 explains "
        f"{done.pc1:.0%} (see the dashboard)"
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
