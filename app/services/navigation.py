"""The closed-loop experiment in SUMO (docs/navigation.md): run the episodes, summarise them.

What ``tdbm navigate`` does, without the printing. :func:`run_navigation` runs every episode
(resuming ``out/episodes.csv``) and writes ``out/summary.json``, ``summary.csv``,
``summary.md`` and one clip per situation; :func:`tune_weights` runs the grid search of the
policies' weights on training seeds and writes the weights file. Each finished episode's row
goes to a callback, warnings to ``warn``. SUMO, pandas and the planner load inside the
functions, so importing this module costs nothing.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from analysis.errors import InputError

if TYPE_CHECKING:
    import pandas as pd

    from analysis.navigation.closed_loop import EpisodeConfig, PolicyWeights

__all__ = [
    "HELD_OUT_OFFSET",
    "NavigationRun",
    "TuningRun",
    "identification_summary",
    "run_navigation",
    "tune_weights",
]

#: The first held-out seed: tuning uses the seeds below it, evaluation those from it on.
HELD_OUT_OFFSET = 1000

#: Given the number of episodes before they run, returns what receives each finished one's row.
EpisodeProgress = Callable[[int], Callable[[dict[str, Any]], None]]
#: Receives one line of report (``progress``) or one warning without its prefix (``warn``).
Report = Callable[[str], None]


def _quiet(line: str) -> None:
    """The default report: nowhere."""


def _no_episode_progress(total: int) -> Callable[[dict[str, Any]], None]:
    return lambda row: None


@dataclass(frozen=True)
class NavigationRun:
    """The summary (as ``summary.json`` holds it) and the ``summary.md`` written beside it."""

    summary: dict[str, Any]
    summary_md: Path


@dataclass(frozen=True)
class TuningRun:
    """The tuned weights document and the file it was written to."""

    doc: dict[str, Any]
    path: Path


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


def _policy_weights(
    weights: str, policies: list[str], seeds: list[int]
) -> tuple[dict[str, PolicyWeights], dict[str, Any] | None]:
    """Each policy's weights, and where tuned ones came from (None: the untuned defaults).

    Tuned weights are refused for seeds they were tuned on: evaluation is on held-out seeds.
    """
    from analysis.navigation.closed_loop import PolicyWeights
    from analysis.navigation.closed_loop.tuning import DEFAULT_TUNED_PATH, load_tuned

    if weights == "default":
        return {p: PolicyWeights() for p in ("base", *policies)}, None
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
    return table, tuned_from


def _template(policy: str, duration_s: float | None) -> EpisodeConfig:
    """The episode every run varies: the defaults, with ``duration_s`` when given."""
    from analysis.navigation.closed_loop import EpisodeConfig

    tpl = EpisodeConfig(situation="a", policy=policy, seed=0)
    return tpl if duration_s is None else replace(tpl, duration_s=duration_s)


def _summarise(
    episodes: pd.DataFrame,
    *,
    configs: list[EpisodeConfig],
    settings: dict[str, Any],
    out: Path,
    model: str,
    n_boot: int,
) -> dict[str, Any]:
    """Means with bootstrap intervals, paired differences, identification and targets."""
    from analysis.navigation.closed_loop.runner import read_identification
    from analysis.navigation.closed_loop.stats import summarise, targets

    summary = summarise(episodes, n_boot=n_boot, seed=0)
    summary["failed_episodes"] = list(episodes.attrs.get("failures", []))
    summary["settings"] = settings
    summary["identification"] = identification_summary(
        read_identification(out / "episodes.csv", configs), model, n_boot=n_boot
    )
    summary["targets"] = targets(summary)
    return summary


def _write_summary(summary: dict[str, Any], out: Path, *, header: str) -> Path:
    """``summary.json``, ``summary.csv`` and ``summary.md`` into ``out``; the last one's path."""
    from analysis.navigation.closed_loop.report import cells_frame, summary_markdown

    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    cells_frame(summary).to_csv(out / "summary.csv", index=False, float_format="%.6g")
    (out / "summary.md").write_text(summary_markdown(summary, header=header))
    return out / "summary.md"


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
    on_episodes: EpisodeProgress = _no_episode_progress,
    progress: Report = _quiet,
    warn: Report = _quiet,
) -> NavigationRun:
    """Run the episodes (resuming ``out/episodes.csv``) and write the summary files.

    ``on_episodes`` is told the number of episodes and gives what receives each one's row;
    ``progress`` gets a line per clip written, ``warn`` each failed episode (not stored: a
    rerun retries it) and a missing renderer.
    """
    from analysis.navigation.closed_loop.runner import releases_of, run_episodes
    from app.services.models import configured_session, resolve_model

    fit = resolve_model(model, session=configured_session, files=True)
    table, tuned_from = _policy_weights(weights, policies, seeds)
    tpl = _template("autonovi", duration_s)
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
        progress=on_episodes(len(configs)), scheduler=scheduler, model=model,
    )  # fmt: skip
    for f in episodes.attrs.get("failures", []):
        warn(f"episode failed (not stored; a rerun retries it): {f}")
    settings = {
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
    summary = _summarise(
        episodes, configs=configs, settings=settings, out=out, model=model, n_boot=n_boot
    )
    header = (
        f"Closed loop, seeds {min(seeds)}..{max(seeds)} ({len(seeds)} per situation × policy), "
        f"{tpl.duration_s:g} s controlled per episode, model {model}, weights "
        f"{'tuned on seeds ' + str(tuned_from['training_seeds']) if tuned_from else 'default'}, "
        f"SUMO {settings['sumo_release']}.\n"
    )
    summary_md = _write_summary(summary, out, header=header)
    if clips:
        _clips(situations, seeds[0], tpl, table, fit, out, progress=progress, warn=warn)
    return NavigationRun(summary=summary, summary_md=summary_md)


def _clips(
    situations: list[str],
    seed: int,
    tpl: EpisodeConfig,
    table: dict[str, PolicyWeights],
    fit: Any,
    out: Path,
    *,
    progress: Report,
    warn: Report,
) -> None:
    """One recorded tdbm-online episode per situation as a clip (the costs and routes)."""
    from analysis.navigation.closed_loop import run_episode

    try:
        from renderer.costmap import render_episode_clip
    except ImportError as exc:  # the renderer's drawing API is a sibling package
        warn(f"no clips ({exc})")
        return
    for s in situations:
        cfg = replace(
            tpl, situation=s, policy="tdbm-online", seed=seed, weights=table["tdbm-online"],
            record=True,
        )  # fmt: skip
        res = run_episode(cfg, fit=fit)
        path = render_episode_clip(res, out / "clips" / f"situation_{s}.mp4")
        progress(f"clip: {path}")


def tune_weights(
    *,
    situations: list[str],
    seeds: list[int],
    model: str,
    weights: str,
    workers: int,
    out: Path,
    duration_s: float | None,
    scheduler: str | None,
    on_episodes: EpisodeProgress = _no_episode_progress,
) -> TuningRun:
    """Grid-search the policies' weights on the training ``seeds`` (episodes resumed from
    ``out/tuning_episodes.csv``); write them to ``weights`` (``tuned`` or ``default``: the
    committed file)."""
    from analysis.navigation.closed_loop.config import TUNED_POLICIES
    from analysis.navigation.closed_loop.tuning import DEFAULT_TUNED_PATH, grid_points, tune
    from app.services.models import configured_session, resolve_model

    if any(s >= HELD_OUT_OFFSET for s in seeds):
        raise InputError(
            f"tuning seeds must be training seeds below {HELD_OUT_OFFSET}; got "
            f"{seeds[0]}..{seeds[-1]} (use --seed-offset 0)"
        )
    target = DEFAULT_TUNED_PATH if weights in ("tuned", "default") else Path(weights)
    tpl = _template("base", duration_s)
    total = len(situations) * len(seeds) * (1 + sum(len(grid_points(p)) for p in TUNED_POLICIES))
    fit = resolve_model(model, session=configured_session, files=True)
    out.mkdir(parents=True, exist_ok=True)
    doc = tune(
        seeds=seeds, situations=situations, fit=fit, model=model, workers=workers,
        work_csv=out / "tuning_episodes.csv", out_json=target, template=tpl,
        progress=on_episodes(total), scheduler=scheduler,
    )  # fmt: skip
    return TuningRun(doc=doc, path=target)
