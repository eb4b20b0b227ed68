"""``tdbm navigate``: the closed-loop experiment of issue #11 in SUMO (docs/navigation.md).

``tdbm navigate --situation all --policy all --seeds 50 --seed-offset 1000 --model PATH
--workers 2 --out DIR`` runs every episode (resumable), then writes ``DIR/episodes.csv``,
``DIR/summary.json`` (means with bootstrap intervals, paired differences, targets),
``DIR/summary.csv``, ``DIR/summary.md`` and one clip per situation. ``--tune`` runs the grid
search of the policies' weights on training seeds instead and writes the weights file.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from analysis.errors import InputError
from app.commands.common import fail

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["register", "run_navigation"]

HELD_OUT_OFFSET = 1000


def _printer(total: int) -> Any:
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


def identification_summary(table: pd.DataFrame, model: str, *, n_boot: int) -> dict[str, Any]:
    """Per situation, the AUC of the risk weight by history length (intervals over episodes),
    from the blind policy's episodes; and the offline AUC on the study's clips when ``model``
    is a fit file of a ``tdbm study simulate`` folder."""
    from analysis.navigation.identification import auc_intervals

    out: dict[str, Any] = {}
    if len(table):
        for sit, g in table.groupby("situation", sort=True):
            out[str(sit)] = {
                "auc_by_history_s": auc_intervals(g, cluster="seed", n_boot=n_boot, seed=0),
                "policy": "tdbm-blind",
            }
    study = Path(model).parent / "study.json"
    if Path(model).is_file() and study.is_file():
        fits = json.loads(study.read_text()).get("fits", {})
        for entry in fits.values():
            if Path(entry.get("path", "")).name == Path(model).name and "identification" in entry:
                out["offline_clips"] = entry["identification"]
    return out


def run_navigation(
    *,
    situations: list[str],
    policies: list[str],
    seeds: list[int],
    out: Path,
    model: str = "paper-2018",
    weights: str = "tuned",
    workers: int = 1,
    duration_s: float | None = None,
    clips: bool = True,
    n_boot: int = 2000,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Run the episodes (resuming ``out/episodes.csv``) and write the summary files; return
    the summary."""
    from dataclasses import replace

    from analysis.navigation.closed_loop import EpisodeConfig
    from analysis.navigation.closed_loop.report import cells_frame, summary_markdown
    from analysis.navigation.closed_loop.runner import (
        read_identification,
        releases_of,
        run_episodes,
    )
    from analysis.navigation.closed_loop.stats import summarise, targets
    from analysis.navigation.closed_loop.tuning import DEFAULT_TUNED_PATH, load_tuned
    from app.services.models import configured_session, resolve_model

    fit = resolve_model(model, session=configured_session, files=True)
    tuned_from = None
    if weights == "default":
        from analysis.navigation.closed_loop import PolicyWeights

        table = {p: PolicyWeights() for p in ("base", *policies)}
    else:
        path = DEFAULT_TUNED_PATH if weights == "tuned" else Path(weights)
        if not path.exists():
            raise InputError(f"--weights {weights}: {path} does not exist (run --tune first)")
        table = load_tuned(path)
        doc = json.loads(path.read_text())
        tuned_from = {"file": str(path), "training_seeds": doc["training_seeds"],
                      "created": doc["created"], "model": doc["model"]}  # fmt: skip
        overlap = sorted(set(seeds) & set(doc["training_seeds"]))
        if overlap:
            raise InputError(
                f"seeds {overlap[:5]} were used to tune {path.name}: evaluate on held-out "
                f"seeds (e.g. --seed-offset {HELD_OUT_OFFSET})"
            )
    tpl = EpisodeConfig(situation="a", policy="autonovi", seed=0)
    if duration_s is not None:
        tpl = replace(tpl, duration_s=duration_s)
    # identification is measured in the blind policy's episodes: its planner ignores the
    # scores, so the traffic it sees is not shaped by identification
    configs = [
        replace(tpl, situation=s, policy=p, seed=k, weights=table[p], identify=p == "tdbm-blind")
        for s in situations
        for p in policies
        for k in seeds
    ]
    out.mkdir(parents=True, exist_ok=True)
    episodes = run_episodes(
        configs, fit=fit, workers=workers, out_csv=out / "episodes.csv",
        progress=_printer(len(configs)), scheduler=scheduler, model=model,
    )  # fmt: skip
    failures = list(episodes.attrs.get("failures", []))
    for f in failures:
        typer.echo(f"warning: episode failed (not stored; a rerun retries it): {f}", err=True)
    summary = summarise(episodes, n_boot=n_boot, seed=0)
    summary["failed_episodes"] = failures
    summary["settings"] = {
        "situations": situations,
        "policies": policies,
        "seeds": [min(seeds), max(seeds)],
        "n_seeds": len(seeds),
        "model": model,
        "model_feature_set": getattr(fit, "feature_set", None),
        "sumo_release": releases_of(episodes),
        "weights": tuned_from or "defaults (untuned)",
        "duration_s": tpl.duration_s,
        "warmup_s": tpl.warmup_s,
        "preroll_s": tpl.preroll_s,
    }
    summary["identification"] = identification_summary(
        read_identification(out / "episodes.csv", configs), model, n_boot=n_boot
    )
    summary["targets"] = targets(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    cells_frame(summary).to_csv(out / "summary.csv", index=False, float_format="%.6g")
    header = (
        f"Closed loop, seeds {min(seeds)}..{max(seeds)} ({len(seeds)} per situation × policy), "
        f"{tpl.duration_s:g} s controlled per episode, model {model}, weights "
        f"{'tuned on seeds ' + str(tuned_from['training_seeds']) if tuned_from else 'default'}, "
        f"SUMO {summary['settings']['sumo_release']}.\n"
    )
    (out / "summary.md").write_text(summary_markdown(summary, header=header))
    if clips:
        _clips(situations, seeds[0], tpl, table, fit, out)
    return summary


def _clips(situations: list[str], seed: int, tpl: Any, table: Any, fit: Any, out: Path) -> None:
    """One recorded tdbm-online episode per situation as a clip (the costs and routes)."""
    from dataclasses import replace

    from analysis.navigation.closed_loop import run_episode

    try:
        from renderer.costmap import render_episode_clip
    except ImportError as exc:  # the renderer's drawing API is a sibling package
        typer.echo(f"warning: no clips ({exc})", err=True)
        return
    for s in situations:
        cfg = replace(
            tpl, situation=s, policy="tdbm-online", seed=seed, weights=table["tdbm-online"],
            record=True,
        )  # fmt: skip
        res = run_episode(cfg, fit=fit)
        path = render_episode_clip(res, out / "clips" / f"situation_{s}.mp4")
        typer.echo(f"clip: {path}")


def _choices(value: str, allowed: tuple[str, ...], option: str) -> list[str]:
    got = list(allowed) if value == "all" else [v.strip() for v in value.split(",") if v.strip()]
    bad = [v for v in got if v not in allowed]
    if bad or not got:
        fail(f"{option} must be {', '.join(allowed)} or all (comma-separated); got {value!r}")
    return got


def register(cli: typer.Typer) -> None:
    @cli.command("navigate")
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
                _tune(sits, seed_list, model, weights, workers, out, duration, scheduler)
                return
            run_navigation(
                situations=sits, policies=pols, seeds=seed_list, out=out, model=model,
                weights=weights, workers=workers, duration_s=duration, clips=clips,
                n_boot=bootstrap, scheduler=scheduler,
            )  # fmt: skip
        except TdbmError as exc:  # SimulationError (SUMO) and every InputError
            fail(str(exc))
        typer.echo((out / "summary.md").read_text())


def _tune(
    sits: list[str],
    seeds: list[int],
    model: str,
    weights: str,
    workers: int,
    out: Path,
    duration: float | None,
    scheduler: str | None,
) -> None:
    from dataclasses import replace

    from analysis.navigation.closed_loop import EpisodeConfig
    from analysis.navigation.closed_loop.config import TUNED_POLICIES
    from analysis.navigation.closed_loop.tuning import DEFAULT_TUNED_PATH, grid_points, tune
    from app.services.models import configured_session, resolve_model

    if any(s >= HELD_OUT_OFFSET for s in seeds):
        raise InputError(
            f"tuning seeds must be training seeds below {HELD_OUT_OFFSET}; got "
            f"{seeds[0]}..{seeds[-1]} (use --seed-offset 0)"
        )
    target = DEFAULT_TUNED_PATH if weights in ("tuned", "default") else Path(weights)
    tpl = EpisodeConfig(situation="a", policy="base", seed=0)
    if duration is not None:
        tpl = replace(tpl, duration_s=duration)
    total = len(sits) * len(seeds) * (1 + sum(len(grid_points(p)) for p in TUNED_POLICIES))
    fit = resolve_model(model, session=configured_session, files=True)
    out.mkdir(parents=True, exist_ok=True)
    doc = tune(
        seeds=seeds, situations=sits, fit=fit, model=model, workers=workers,
        work_csv=out / "tuning_episodes.csv", out_json=target, template=tpl,
        progress=_printer(total), scheduler=scheduler,
    )  # fmt: skip
    for p, entry in doc["policies"].items():
        typer.echo(f"{p}: {entry['weights']}")
    typer.echo(f"weights: {target}")
