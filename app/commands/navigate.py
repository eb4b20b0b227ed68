"""``tdbm navigate``: the closed-loop comparison of the AutonoVi and TDBM costs in SUMO (§7)."""

from __future__ import annotations

import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from app.commands.common import fail, progress

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["register", "run_navigation"]


def _fit(model: str) -> Any:
    from analysis.mapping import paper_2018

    if model == "paper-2018":
        return paper_2018()
    from sqlalchemy.orm import Session

    from app.db import make_engine
    from app.services.planner import PlannerError, load_fit
    from app.settings import get_settings

    engine = make_engine(get_settings().database_url)
    try:
        with Session(engine) as session:
            return load_fit(session, int(model) if model.isdigit() else model)
    except PlannerError as exc:
        raise ValueError(f"--model {model}: {exc.detail}") from None
    finally:
        engine.dispose()


def run_navigation(
    *,
    situations: list[str],
    policies: list[str],
    seeds: list[int],
    out: Path,
    duration_s: float = 30.0,
    scores: str = "online",
    model: str = "paper-2018",
    clips: bool = True,
) -> pd.DataFrame:
    """Run every episode, write ``episodes.csv``, ``summary.csv``, ``summary.md`` (and one
    clip per situation under ``clips/``) into ``out``; return the summary."""
    import pandas as pd

    from analysis.navigation.closed_loop import (
        EpisodeConfig,
        run_episode,
        summarise,
        summary_markdown,
    )

    fit = _fit(model)
    out.mkdir(parents=True, exist_ok=True)
    configs = [
        EpisodeConfig(situation=s, policy=p, seed=k, duration_s=duration_s, scores=scores)
        for s in situations
        for k in seeds
        for p in policies
    ]
    rows = []
    with tempfile.TemporaryDirectory(prefix="tdbm-navigate-") as work:
        for cfg in progress(configs, total=len(configs), description="episodes"):
            res = run_episode(cfg, workdir=work, fit=fit)
            rows.append({**{k: v for k, v in asdict(cfg).items() if k != "record"}, **res.metrics})
        episodes = pd.DataFrame(rows)
        episodes.to_csv(out / "episodes.csv", index=False, float_format="%.4g")
        summary = summarise(episodes)
        summary.to_csv(out / "summary.csv", index=False, float_format="%.4g")
        header = (
            f"Closed loop, {len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), {duration_s:g} s "
            f"controlled per episode, scores {scores}, model {model}.\n\n"
        )
        (out / "summary.md").write_text(header + summary_markdown(summary))
        if clips:
            try:
                from renderer.costmap import render_episode_clip
            except ImportError as exc:  # the renderer's drawing API is a sibling module
                typer.echo(f"warning: no clips ({exc})", err=True)
            else:
                for s in situations:
                    cfg = EpisodeConfig(
                        situation=s,
                        policy="tdbm",
                        seed=seeds[0],
                        duration_s=duration_s,
                        scores=scores,
                        record=True,
                    )
                    res = run_episode(cfg, workdir=work, fit=fit)
                    path = render_episode_clip(res, out / "clips" / f"situation_{s}.mp4")
                    typer.echo(f"clip: {path}")
    return summary


def register(cli: typer.Typer) -> None:
    @cli.command("navigate")
    def navigate(
        situation: Annotated[
            str, typer.Option(help="a (weaver ahead), b (tailgater), c (dense slow traffic) or all")
        ] = "all",
        policy: Annotated[str, typer.Option(help="autonovi, tdbm or both")] = "both",
        seeds: Annotated[
            int,
            typer.Option(min=1, max=1000, help="episodes per situation and policy (seeds 0..N-1)"),
        ] = 20,
        out: Annotated[
            Path, typer.Option(help="folder for the CSV/Markdown tables and clips")
        ] = Path("navigation"),
        duration: Annotated[
            float, typer.Option(min=1.0, max=600.0, help="controlled seconds per episode")
        ] = 30.0,
        scores: Annotated[
            str,
            typer.Option(
                help="online (each neighbour's last 15 s) or by-type (model median per driver type)"
            ),
        ] = "online",
        model: Annotated[str, typer.Option(help="paper-2018, latest or a fit id")] = "paper-2018",
        clips: Annotated[bool, typer.Option(help="render one clip per situation")] = True,
    ) -> None:
        """Closed-loop comparison of AutonoVi's and TDBM's proximity cost in SUMO (paper §V)."""
        sits = ["a", "b", "c"] if situation == "all" else [situation]
        pols = ["autonovi", "tdbm"] if policy == "both" else [policy]
        if any(s not in ("a", "b", "c") for s in sits):
            fail(f"--situation must be a, b, c or all; got {situation!r}")
        if any(p not in ("autonovi", "tdbm") for p in pols):
            fail(f"--policy must be autonovi, tdbm or both; got {policy!r}")
        if scores not in ("online", "by-type"):
            fail(f"--scores must be online or by-type; got {scores!r}")
        from analysis.simulation import SimulationError

        try:
            summary = run_navigation(
                situations=sits,
                policies=pols,
                seeds=list(range(seeds)),
                out=out,
                duration_s=duration,
                scores=scores,
                model=model,
                clips=clips,
            )
        except (SimulationError, ValueError) as exc:
            fail(str(exc))
        typer.echo((out / "summary.md").read_text())
        del summary
