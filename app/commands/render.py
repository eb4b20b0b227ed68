"""``tdbm render``: top-down clips of target vehicles, a poster each, and a manifest."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from app.commands.common import cli_errors, fail

if TYPE_CHECKING:
    from renderer.clips import ClipPlan

__all__ = ["commands", "format_spread", "render"]

commands = typer.Typer()


def format_spread(plan: ClipPlan) -> list[str]:
    """Lines describing how the chosen windows spread over the candidates' quantile bins."""
    lines = [f"{len(plan.jobs)} clip(s) chosen from {plan.n_candidates} candidate windows"]
    if plan.spread is None:
        return lines
    lines.append("spread over the candidates (bins and strata holding a chosen window):")
    for row in plan.spread.to_dict("records"):
        if row["kind"] == "stratum":
            lines.append(
                f"  {row['key']}: {row['n_chosen']} chosen (wanted {row['bins']}) "
                f"of {row['n_candidates']} candidate windows"
            )
        elif row["bins"] == 0:
            lines.append(f"  {row['key']}: undefined for every candidate (no data)")
        else:
            lines.append(
                f"  {row['key']}: {row['covered']}/{row['bins']} quantile bins; "
                f"candidates {row['cand_min']:.3g}..{row['cand_max']:.3g}, "
                f"chosen {row['chosen_min']:.3g}..{row['chosen_max']:.3g}"
            )
    return lines


@contextmanager
def _os_errors() -> Iterator[None]:
    """File-system failures (output folder is a file, disk full, ...) as one line, too."""
    try:
        yield
    except (FileNotFoundError, PermissionError):
        raise  # cli_errors words these (and TrackDataError, a ValueError)
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        fail(f"{where}{exc.strerror or exc}")


@contextmanager
def _progress_bar() -> Iterator[Callable[[int, int, str, bool], None] | None]:
    """A rich progress callback on a terminal; None (quiet) when stderr is not a TTY."""
    if not sys.stderr.isatty():
        yield None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, transient=True) as bar:
        task = bar.add_task("render", total=None)

        def update(done: int, total: int, clip_id: str, skipped: bool) -> None:
            bar.update(task, completed=done, total=total, description=f"render {clip_id}")

        yield update


@commands.command("render")
def render(
    tracks: Annotated[
        list[Path], typer.Argument(help="Trajectory files (NGSIM, highD, SUMO FCD).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Folder for the clips and manifest.json.")],
    n: Annotated[
        int | None,
        typer.Option("--n", help="Clips to choose (diverse: default 12; all: a cap)."),
    ] = None,
    seconds: Annotated[float, typer.Option("--seconds", help="Clip length W in seconds.")] = 15.0,
    fps: Annotated[int, typer.Option("--fps", help="Video frame rate (frames per second).")] = 30,
    size: Annotated[
        str, typer.Option("--size", help="WIDTHxHEIGHT in pixels, both even.")
    ] = "960x540",
    select: Annotated[
        str,
        typer.Option("--select", help="diverse | all | ids:ID,ID,... (target vehicles)."),
    ] = "diverse",
    workers: Annotated[
        int | None, typer.Option("--workers", help="Worker processes (default: cores).")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the diverse choice.")] = 0,
    format: Annotated[  # noqa: A002 - the documented option name
        str, typer.Option("--format", help="auto | ngsim | highd | sumo.")
    ] = "auto",
    px_per_m: Annotated[
        float | None,
        typer.Option(
            "--px-per-m",
            help="Scale of every clip in pixels per metre (default: chosen from the widest "
            "road so it fills most of the frame height, 16-24 px/m).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="dask.distributed scheduler address, or 'local' for a LocalCluster: "
            "render clips as Dask tasks there (workers must share --out).",
        ),
    ] = None,
) -> None:
    """Render top-down clips (H.264 MP4 + poster PNG) of target windows and a manifest."""
    from app.services.rendering import render_track_files

    with cli_errors(), _os_errors(), _progress_bar() as bar:
        run = render_track_files(
            tracks=tracks, out=out, n=n, seconds=seconds, fps=fps, size=size, select=select,
            workers=workers, seed=seed, format=format, px_per_m=px_per_m, scheduler=scheduler,
            on_plan=_show_plan, on_progress=bar,
        )  # fmt: skip
    typer.echo(f"{run.rendered} rendered, {run.skipped} already present -> {run.manifest}")


def _show_plan(plan: ClipPlan) -> None:
    """The renderer's notes (stderr) and how the chosen windows spread (stdout)."""
    for line in plan.notes:
        typer.echo(f"note: {line}", err=True)
    for line in format_spread(plan):
        typer.echo(line)
