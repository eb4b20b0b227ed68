"""``tdbm simulate-traffic`` and ``tdbm traffic-figure``: SUMO sample traffic and its box plots."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from app.commands.common import fail

__all__ = ["commands", "simulate_traffic_command", "traffic_figure_command"]

commands = typer.Typer()

# The defaults live in analysis.simulation, which loads pandas: naming them in the help rather
# than importing them keeps `tdbm --help` fast (every command module loads at start-up).


@commands.command("simulate-traffic")
def simulate_traffic_command(
    out: Annotated[
        Path, typer.Option("--out", help="Tracks file to write (NGSIM .txt or .txt.gz).")
    ],
    minutes: Annotated[float, typer.Option("--minutes", help="Recorded duration [min].")] = 5.0,
    lanes: Annotated[int, typer.Option("--lanes", help="Through lanes.")] = 5,
    length_m: Annotated[
        float, typer.Option("--length-m", help="Recorded section length [m].")
    ] = 500.0,
    mix: Annotated[
        str | None,
        typer.Option(
            "--mix",
            help="Driver-type shares TYPE=SHARE,... [default: DEFAULT_MIX of "
            "analysis/simulation/drivers.py, the committed sample's mix]",
        ),
    ] = None,
    demand: Annotated[float, typer.Option("--demand", help="Demand [veh/h/lane].")] = 800.0,
    seed: Annotated[int, typer.Option("--seed", help="SUMO and weaving random seed.")] = 0,
    on_ramp: Annotated[
        bool, typer.Option("--on-ramp/--no-on-ramp", help="Add an on-ramp.")
    ] = False,
    warmup_s: Annotated[float, typer.Option("--warmup-s", help="Unrecorded warm-up [s].")] = 60.0,
    lateral_resolution: Annotated[
        float, typer.Option("--lateral-resolution", help="SUMO sublane width [m].")
    ] = 0.8,
    sumo_dir: Annotated[
        Path | None,
        typer.Option("--sumo-dir", help="Keep the SUMO net/route/config files here."),
    ] = None,
) -> None:
    """Simulate freeway traffic of known driver types in SUMO and write it in NGSIM format.

    Also writes FILE.types.csv (vehicle_id, driver_type, SUMO parameters) and FILE.meta.json
    (the SUMO release and these settings) beside the tracks.
    """
    from analysis.simulation import DEFAULT_MIX, FreewayLayout, SimulationError, parse_mix
    from app.services.traffic import simulate_sample_traffic

    try:
        shares = parse_mix(DEFAULT_MIX if mix is None else mix)
        layout = FreewayLayout(lanes=lanes, length_m=length_m, on_ramp=on_ramp)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    try:
        with _fraction_bar("simulating") as bar:
            run = simulate_sample_traffic(
                out=out, minutes=minutes, layout=layout, demand_vphpl=demand, mix=shares,
                seed=seed, warmup_s=warmup_s, lateral_resolution_m=lateral_resolution,
                workdir=sumo_dir, progress=bar,
            )  # fmt: skip
    except (SimulationError, ValueError) as err:
        fail(str(err), code=1)
    typer.echo(
        f"wrote {run.tracks_file} ({run.n_vehicles} vehicles, {run.n_rows} rows, "
        f"{run.tracks_file.stat().st_size} bytes) and {run.types_file}, SUMO {run.sumo_release}; "
        + ", ".join(f"{k}={v}" for k, v in run.counts.items())
    )


@contextmanager
def _fraction_bar(description: str) -> Iterator[Callable[[float], None] | None]:
    """A rich bar fed with the done fraction (0..1) on a terminal; None when stderr is not a
    TTY (logs)."""
    if not sys.stderr.isatty():
        yield None
        return
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task(description, total=1.0)
        yield lambda f: bar.update(task, completed=f)


@commands.command("traffic-figure")
def traffic_figure_command(
    out: Annotated[Path, typer.Option("--out", help="PNG to write.")],
    tracks: Annotated[
        Path | None,
        typer.Argument(
            help="Simulated tracks (with FILE.types.csv) [default: the committed sample "
            "traffic, analysis/data/sample_traffic.txt.gz]",
            show_default=False,
        ),
    ] = None,
    window_s: Annotated[
        float,
        typer.Option("--window-s", help="Feature window from each vehicle's first frame [s]."),
    ] = 10.0,
) -> None:
    """Box plots of the ten features per driver type of simulated traffic (PNG)."""
    from analysis.simulation import SAMPLE_TRAFFIC, types_path
    from analysis.simulation.figures import feature_table, plot_feature_boxes
    from analysis.tracks import TrackDataError

    tracks = SAMPLE_TRAFFIC if tracks is None else tracks
    try:
        table = feature_table(tracks, types_path(tracks), window_s=window_s)
    except (TrackDataError, ValueError) as err:
        fail(str(err), code=1)
    plot_feature_boxes(table, out)
    typer.echo(f"wrote {out} ({len(table)} vehicles)")
