"""``tdbm navigate``: the closed-loop experiment in SUMO (docs/navigation.md).

``tdbm navigate --situation all --policy all --seeds 50 --seed-offset 1000 --model PATH
--workers 2 --out DIR`` runs every episode (resumable), then writes ``DIR/episodes.csv``,
``DIR/summary.json`` (means with bootstrap intervals, paired differences, targets),
``DIR/summary.csv``, ``DIR/summary.md`` and one clip per situation. ``--tune`` runs the grid
search of the policies' weights on training seeds instead and writes the weights file.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from app.commands.common import fail, warn
from app.services.navigation import HELD_OUT_OFFSET, run_navigation, tune_weights

__all__ = ["commands", "navigate"]

commands = typer.Typer()


def _printer(total: int) -> Callable[[dict[str, Any]], None]:
    """What prints each finished episode of ``total`` on stderr, with the time since now."""
    state = {"n": 0, "t0": time.monotonic()}

    def show(row: dict[str, Any]) -> None:
        state["n"] += 1
        err = f" FAILED: {row['error']}" if "error" in row else ""
        el = time.monotonic() - state["t0"]
        print(
            f"[{state['n']}/{total} {el:6.0f}s] {row['situation']} {row['policy']} seed "
            f"{row['seed']}: exposure {row.get('exposure_high_risk_s', float('nan')):.1f} s{err}",
            file=sys.stderr,
            flush=True,
        )

    return show


@commands.command("navigate")
def navigate(
    situation: Annotated[
        str,
        typer.Option(
            help="a (lane switcher), b (tailgater), c (dense, brake checker), "
            "d (cutter), e (free traffic), a-scripted..d-scripted (the scripted transfer "
            "test), stress (attacks on the safety layer), comma-separated, or all"
        ),  # fmt: skip
    ] = "all",
    policy: Annotated[
        str,
        typer.Option(
            help="autonovi, tdbm-blind, tdbm-online, tdbm-oracle, comma-separated, or all"
        ),  # fmt: skip
    ] = "all",
    seeds: Annotated[int, typer.Option(min=1, max=1000, help="seeds per cell")] = 50,
    seed_offset: Annotated[
        int,
        typer.Option(min=0, help="first seed (held-out seeds start at 1000; tuning uses 0..)"),
    ] = HELD_OUT_OFFSET,
    model: Annotated[
        str, typer.Option(help="paper-2018, a fit JSON path, latest or a fit id")
    ] = "paper-2018",
    weights: Annotated[
        str,
        typer.Option(help="tuned (the committed file), default (untuned) or a weights JSON"),
    ] = "tuned",
    workers: Annotated[int, typer.Option(min=1, max=64, help="processes")] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option(
            help="run the episodes as Dask tasks: 'local' (a LocalCluster) or a scheduler "
            "address (tcp://host:8786); --workers is then unused"
        ),
    ] = None,
    out: Annotated[Path, typer.Option(help="output folder")] = Path("navigation"),
    duration: Annotated[
        float | None, typer.Option(min=1.0, max=600.0, help="controlled seconds per episode")
    ] = None,
    clips: Annotated[bool, typer.Option(help="render one clip per situation")] = True,
    bootstrap: Annotated[int, typer.Option(min=100, help="bootstrap resamples")] = 2000,
    tune: Annotated[
        bool,
        typer.Option(
            help="grid-search the policies' weights on the seeds instead; writes "
            "--weights (default: the committed file)"
        ),  # fmt: skip
    ] = False,
) -> None:
    """Closed-loop comparison of AutonoVi and TDBM (blind, online, oracle) in SUMO."""
    from analysis.errors import TdbmError
    from analysis.navigation.closed_loop import POLICIES, SITUATIONS

    sits = _choices(situation, tuple(SITUATIONS), "--situation")
    pols = _choices(policy, POLICIES, "--policy")
    seed_list = list(range(seed_offset, seed_offset + seeds))
    try:
        if tune:
            tuned = tune_weights(
                situations=sits, seeds=seed_list, model=model, weights=weights,
                workers=workers, out=out, duration_s=duration, scheduler=scheduler,
                on_episodes=_printer,
            )  # fmt: skip
            _print_weights(tuned.doc, tuned.path)
            return
        run = run_navigation(
            situations=sits, policies=pols, seeds=seed_list, out=out, model=model,
            weights=weights, workers=workers, duration_s=duration, clips=clips,
            n_boot=bootstrap, scheduler=scheduler, on_episodes=_printer, progress=typer.echo,
            warn=warn,
        )  # fmt: skip
    except TdbmError as exc:  # SimulationError (SUMO) and every InputError
        fail(str(exc))
    typer.echo(run.summary_md.read_text())


def _print_weights(doc: dict[str, Any], path: Path) -> None:
    for p, entry in doc["policies"].items():
        typer.echo(f"{p}: {entry['weights']}")
    typer.echo(f"weights: {path}")


def _choices(value: str, allowed: tuple[str, ...], option: str) -> list[str]:
    got = list(allowed) if value == "all" else [v.strip() for v in value.split(",") if v.strip()]
    bad = [v for v in got if v not in allowed]
    if bad or not got:
        fail(f"{option} must be {', '.join(allowed)} or all (comma-separated); got {value!r}")
    return got
