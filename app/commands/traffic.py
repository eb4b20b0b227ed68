"""``tdbm simulate-traffic`` and ``tdbm traffic-figure``: SUMO sample traffic and its box plots."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

from app.commands.common import fail

__all__ = ["commands", "simulate_traffic_command", "traffic_figure_command"]

commands = typer.Typer()

# The defaults live in analysis.simulation, which loads pandas: naming them in the help rather
# than importing them keeps `tdbm --help` fast (every command module loads at start-up).


@commands.command("simulate-traffic")
def simulate_traffic_command(
    out: Path = typer.Option(..., "--out", help="Tracks file to write (NGSIM .txt or .txt.gz)."),
    minutes: float = typer.Option(5.0, "--minutes", help="Recorded duration [min]."),
    lanes: int = typer.Option(5, "--lanes", help="Through lanes."),
    length_m: float = typer.Option(500.0, "--length-m", help="Recorded section length [m]."),
    mix: str | None = typer.Option(
        None,
        "--mix",
        help="Driver-type shares TYPE=SHARE,... [default: DEFAULT_MIX of "
        "analysis/simulation/drivers.py, the committed sample's mix]",
    ),
    demand: float = typer.Option(800.0, "--demand", help="Demand [veh/h/lane]."),
    seed: int = typer.Option(0, "--seed", help="SUMO and weaving random seed."),
    on_ramp: bool = typer.Option(False, "--on-ramp/--no-on-ramp", help="Add an on-ramp."),
    warmup_s: float = typer.Option(60.0, "--warmup-s", help="Unrecorded warm-up [s]."),
    lateral_resolution: float = typer.Option(
        0.8, "--lateral-resolution", help="SUMO sublane width [m]."
    ),
    sumo_dir: Path | None = typer.Option(
        None, "--sumo-dir", help="Keep the SUMO net/route/config files here."
    ),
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
    tracks: Path | None = typer.Argument(
        None,
        help="Simulated tracks (with FILE.types.csv) [default: the committed sample traffic, "
        "analysis/data/sample_traffic.txt.gz]",
        show_default=False,
    ),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    window_s: float = typer.Option(
        10.0, "--window-s", help="Feature window from each vehicle's first frame [s]."
    ),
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
