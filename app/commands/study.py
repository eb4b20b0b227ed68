"""``tdbm study simulate``: the whole study, simulated, through the platform's real components.

Traffic of the study's driver mix, diverse clips of it, the survey server on its own database,
style-perceiving raters over HTTP and two refits (``paper`` and ``extended``), all in ``--out``:
:mod:`app.services.study` describes the steps and the files. The command takes the port first
(``--port``, default any free one), so a port in use stops the study at once, then prints each
step's outcome and the fit ids.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from app.commands.common import cli_errors, fail, listen_or_fail

__all__ = ["commands", "simulate"]

commands = typer.Typer()
study = typer.Typer(help="Simulated studies through the platform's real components.")
commands.add_typer(study, name="study")


@study.command("simulate")
def simulate(
    out: Annotated[Path, typer.Option(help="Folder for the study's files.")],
    minutes: Annotated[float, typer.Option(min=1.0, help="Simulated traffic [min].")] = 6.0,
    lanes: Annotated[int, typer.Option(min=2, max=6, help="Freeway lanes.")] = 3,
    demand: Annotated[float, typer.Option(help="Demand [veh/h/lane].")] = 1000.0,
    clips: Annotated[int, typer.Option(min=4, help="Clips to render and rate.")] = 60,
    raters: Annotated[int, typer.Option(min=2, help="Simulated participants.")] = 150,
    clips_per_participant: Annotated[int, typer.Option(min=1)] = 20,
    attention_checks: Annotated[int, typer.Option(min=0)] = 2,
    extended_threshold: Annotated[
        float,
        typer.Option(help="Lasso selection threshold (log10 α) of the extended fit."),
    ] = -1.5,
    n_boot: Annotated[int, typer.Option(min=0, help="Bootstrap replicates per fit.")] = 200,
    seed: Annotated[int, typer.Option(help="Seed of traffic, clips and raters.")] = 0,
    workers: Annotated[int | None, typer.Option(help="Render processes.")] = None,
    port: Annotated[
        int,
        typer.Option(min=0, max=65535, help="Port of the study's server (0: any free one)."),
    ] = 0,
) -> None:
    """Simulate a whole study: traffic, clips, server, style-perceiving raters, two fits."""
    from analysis.errors import DependencyError
    from app.services.study import StudySettings, run_study

    settings = StudySettings(
        minutes=minutes, lanes=lanes, demand_vphpl=demand, clips=clips, raters=raters,
        clips_per_participant=clips_per_participant, attention_checks=attention_checks,
        extended_threshold=extended_threshold, n_boot=n_boot, seed=seed, render_workers=workers,
    )  # fmt: skip
    # The port before the traffic and the clips: a taken one stops the study at once.
    sock = listen_or_fail("127.0.0.1", port)
    with sock, cli_errors():
        try:
            done = run_study(out, settings, sock=sock, progress=typer.echo)
        except DependencyError as exc:  # SUMO, or the study's server (run_study says which)
            fail(f"study: {exc}", code=1)
    ids = " ".join(f"{k}={v['id']}" for k, v in done.record["fits"].items())
    typer.echo(f"fit ids: {ids}")
