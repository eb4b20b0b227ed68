"""Many episodes across processes, into a resumable ``episodes.csv``.

libsumo runs one simulation per process, so episodes run in a
:class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start method (a fresh
interpreter per worker: no libsumo state is inherited), or as Dask tasks on the single-threaded
worker processes of a cluster (``scheduler``: an address, or ``"local"`` for a LocalCluster,
:mod:`analysis.cluster`). Each worker gets the model once (pickled to the pool's initializer, or
scattered to every Dask worker). An episode's randomness comes from its own seed only
(SUMO's seed and ``default_rng([seed, situation])``), so a row does not depend on the worker
that ran it or on the order; rows are written sorted by situation, policy and seed, so the
file is the same for any worker count.

Resuming: rows already in the output file with the same ``config_key`` (a digest of every
setting but situation, policy and seed, :meth:`EpisodeConfig.key`) are kept and not re-run.
Each finished episode is appended at once, so an interrupted run loses at most the episodes
in flight; the file is rewritten sorted at the end.

Every row names the SUMO release that ran it (``sumo_release``). A file whose rows name another
release (or none: files from before the column) is refused rather than resumed: two releases
are two simulations, and a table mixing them would differ silently from either.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from analysis.errors import InputError
from analysis.navigation.closed_loop.config import EpisodeConfig
from analysis.simulation.release import sumo_release

if TYPE_CHECKING:
    from analysis.mapping import Fit

__all__ = [
    "MODEL_POLICIES",
    "ORDER",
    "check_same_release",
    "episode_row",
    "fit_digest",
    "read_episodes",
    "read_identification",
    "releases_of",
    "run_episodes",
    "stamp_model",
]

#: Where a row carries its episode's identification rows (written to ``identification.csv``
#: beside ``episodes.csv``, not to it).
IDENTIFICATION = "_identification"

#: Row order of ``episodes.csv``.
ORDER: tuple[str, ...] = ("situation", "policy", "seed")

_FIT: Any = None


def episode_row(cfg: EpisodeConfig, metrics: dict[str, float], *, release: str) -> dict[str, Any]:
    """One ``episodes.csv`` row: the config's columns, the SUMO release, then the metrics."""
    return {**cfg.row(), "sumo_release": release, **metrics}


def releases_of(episodes: pd.DataFrame) -> str:
    """The SUMO release the rows name (``"unrecorded"`` for files from before the column)."""
    if "sumo_release" not in episodes.columns or not len(episodes):
        return "unrecorded"
    return ", ".join(sorted({str(v) for v in episodes["sumo_release"]}))


def check_same_release(have: pd.DataFrame, path: Path, release: str) -> None:
    """Refuse to resume ``path`` when its rows were made with another SUMO release."""
    found = releases_of(have)
    if found != release:
        raise InputError(
            f"{path}: its episodes were run with SUMO {found} and this is "
            f"SUMO {release}; two releases simulate differently, so they are not resumed into "
            f"one table: write to a new --out"
        )


def _init(fit: Fit) -> None:
    global _FIT
    _FIT = fit


def _run_one(cfg: EpisodeConfig, fit: Fit | None = None) -> dict[str, Any]:
    from analysis.navigation.closed_loop.episode import run_episode
    from analysis.simulation import SimulationError

    try:
        res = run_episode(cfg, fit=_FIT if fit is None else fit)
    except SimulationError as exc:
        return {**cfg.row(), "error": str(exc)}
    row = episode_row(cfg, res.metrics, release=sumo_release())
    if res.identification:
        keys = {k: row[k] for k in ("situation", "policy", "seed", "config_key")}
        row[IDENTIFICATION] = [{**keys, **r} for r in res.identification]
    return row


def _run_on_dask(
    todo: Sequence[EpisodeConfig],
    fit: Fit,
    scheduler: str,
    finished: Callable[[dict[str, Any]], None],
) -> None:
    """Run ``todo`` as Dask tasks, reporting each row as it finishes (in any order: the file is
    sorted at the end, so it is the same for any scheduler)."""
    from distributed import as_completed

    from analysis.cluster import dask_client

    with dask_client(scheduler) as client:
        shared_fit = client.scatter(fit, broadcast=True)
        # pure=False: two episodes are never "the same computation" to Dask's cache
        futures = client.map(_run_one, list(todo), fit=shared_fit, pure=False)
        for future in as_completed(futures):
            finished(future.result())


#: Policies whose rows depend on the model: the online and oracle scores, and the blind
#: policy's identification rows (its driving does not use the model).
MODEL_POLICIES: frozenset[str] = frozenset({"tdbm-blind", "tdbm-online", "tdbm-oracle"})


def fit_digest(fit: Fit) -> str:
    """A sha256 of the fit's JSON form: the identity of a model across files and runs."""
    text = json.dumps(fit.to_dict(), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def stamp_model(out_dir: Path, fit: Fit, spec: str, policies: Sequence[str]) -> None:
    """Record which model a results folder's model-dependent rows came from (``model.json``),
    and refuse to add rows of another model to it.

    A row's ``config_key`` holds every setting of its episode but not the model (the model is
    an argument of the run, not of an episode), so without this check a rerun with another
    ``--model`` would resume past the online and oracle rows of the first model and report
    them as the second's. :func:`run_episodes` stamps the folder of every results file it
    resumes (the evaluation's ``episodes.csv`` and the tuning's ``tuning_episodes.csv``).

    Raises
    ------
    InputError
        When the folder's stamp names another model and this run has a policy of
        :data:`MODEL_POLICIES`.
    """
    if not MODEL_POLICIES & set(policies):
        return
    path = Path(out_dir) / "model.json"
    digest = fit_digest(fit)
    if path.exists():
        before = json.loads(path.read_text())
        if before.get("sha256") != digest:
            raise InputError(
                f"{out_dir} holds results of another model ({before.get('model')!r}, sha256 "
                f"{str(before.get('sha256'))[:12]}…) and --model {spec!r} is a different one: "
                "its online, oracle and identification rows would be mixed; use a new --out"
            )
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"model": spec, "sha256": digest}, indent=1) + "\n")


def identification_path(out_csv: Path) -> Path:
    """The identification rows' file beside an episodes file (``episodes_identification.csv``)."""
    return out_csv.with_name(out_csv.stem + "_identification.csv")


def _append_csv(path: Path, frame: pd.DataFrame) -> None:
    """Append rows, in the columns of the file's header (written first if there is none)."""
    if not path.exists() or path.stat().st_size == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(path, index=False)
    else:
        cols = list(pd.read_csv(path, nrows=0).columns)  # the header only
        frame.reindex(columns=cols).to_csv(path, mode="a", header=False, index=False)


def read_identification(out_csv: str | Path, configs: Sequence[EpisodeConfig]) -> pd.DataFrame:
    """The identification rows of ``configs`` beside ``out_csv`` (resumed episodes included;
    empty when none identified). Read from the file rather than carried in the episodes'
    ``attrs``: pandas deep-copies ``attrs`` on every operation on a frame."""
    path = identification_path(Path(out_csv))
    if not path.exists():
        return pd.DataFrame()
    table = pd.read_csv(path, dtype={"situation": str, "policy": str, "config_key": str})
    keys = {(c.situation, c.policy, c.seed, c.key()) for c in configs}
    mask = [
        (str(r.situation), str(r.policy), int(r.seed), str(r.config_key)) in keys
        for r in table.itertuples()
    ]
    return table[mask].reset_index(drop=True)


def read_episodes(path: str | Path) -> pd.DataFrame:
    """An ``episodes.csv`` (situation read as text: ``a``…``d``)."""
    # rewritten rows must keep every digit: pandas >= 3 parses floats exactly by default
    # (and deprecates the option), older pandas needs "round_trip"
    exact = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
    return pd.read_csv(path, dtype={"situation": str, "policy": str, "config_key": str}, **exact)


def _sorted(df: pd.DataFrame) -> pd.DataFrame:
    return df.sort_values(list(ORDER), kind="mergesort").reset_index(drop=True)


def run_episodes(
    configs: Sequence[EpisodeConfig],
    *,
    fit: Fit,
    workers: int = 1,
    out_csv: str | Path | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    scheduler: str | None = None,
    model: str = "the given fit",
) -> pd.DataFrame:
    """Run every config not already in ``out_csv``; return all rows of these configs, sorted.

    Parameters
    ----------
    configs : sequence of EpisodeConfig
    fit : analysis.mapping.Fit
        The model of ``tdbm-online`` / ``tdbm-oracle``.
    workers : int
        Processes (1 = run in this process); ignored with ``scheduler``.
    out_csv : path, optional
        Results file, read to resume and appended to as episodes finish.
    progress : callable, optional
        Called with each finished row (also rows that failed, with an ``error`` column).
    scheduler : str, optional
        Run as Dask tasks on the cluster at this address, or on a LocalCluster (``"local"``).
    model : str
        How the caller names ``fit`` (its ``--model``), for the folder's stamp
        (:func:`stamp_model`: a results folder keeps to one model).

    Returns
    -------
    DataFrame
        The rows, sorted; ``attrs["failures"]`` lists the episodes that failed (SUMO could
        not place the scene, ...) as ``"situation/policy/seed N: reason"``: they are not
        stored, so a rerun tries them again, and the paired statistics use the seeds both
        policies have.
    """
    if workers < 1:
        raise InputError(f"workers must be >= 1; got {workers}")
    out = Path(out_csv) if out_csv is not None else None
    have = _resumable(out, fit, model, configs)
    done = {_row_key(r) for r in have.itertuples()}
    todo = [c for c in configs if (c.situation, c.policy, c.seed, c.key()) not in done]
    finished = _Finished(out, progress)
    _dispatch(todo, fit, workers, scheduler, finished)
    new = pd.DataFrame(finished.rows)
    rows = pd.concat([have, new], ignore_index=True) if len(have) else new
    if out is not None and len(rows):
        _rewrite_sorted(out, rows)
    if not len(rows):
        rows.attrs["failures"] = finished.errors
        return rows
    keys = {(c.situation, c.policy, c.seed, c.key()) for c in configs}
    got = _sorted(rows[[_row_key(r) in keys for r in rows.itertuples()]])
    got.attrs["failures"] = finished.errors
    return got


def _row_key(r: Any) -> tuple[str, str, int, str]:
    """The identity of a row (from ``itertuples``): situation, policy, seed, config key."""
    return (str(r.situation), str(r.policy), int(r.seed), str(r.config_key))


def _resumable(
    out: Path | None, fit: Fit, model: str, configs: Sequence[EpisodeConfig]
) -> pd.DataFrame:
    """The rows already in ``out`` (empty without one), after stamping its folder with the
    model and checking its rows are of this SUMO release."""
    if out is None:
        return pd.DataFrame()
    stamp_model(out.parent, fit, model, [c.policy for c in configs])
    have = read_episodes(out) if out.exists() else pd.DataFrame()
    if len(have):
        check_same_release(have, out, sumo_release())
    return have


class _Finished:
    """Takes each finished row: keeps it (appending it and its identification rows to the
    files at once, so an interrupted run loses only the episodes in flight) or notes its
    failure, then reports it to ``progress``."""

    def __init__(self, out: Path | None, progress: Callable[[dict[str, Any]], None] | None) -> None:
        self.out = out
        self.progress = progress
        self.rows: list[dict[str, Any]] = []
        self.errors: list[str] = []

    def __call__(self, row: dict[str, Any]) -> None:
        out = self.out
        if "error" in row:
            self.errors.append(
                f"{row['situation']}/{row['policy']}/seed {row['seed']}: {row['error']}"
            )
        else:
            ident = row.pop(IDENTIFICATION, [])
            if out is not None and ident:
                _append_csv(identification_path(out), pd.DataFrame(ident))
            self.rows.append(row)
            if out is not None:
                _append_csv(out, pd.DataFrame([row]))
        if self.progress is not None:
            self.progress(row)


def _dispatch(
    todo: Sequence[EpisodeConfig],
    fit: Fit,
    workers: int,
    scheduler: str | None,
    finished: Callable[[dict[str, Any]], None],
) -> None:
    """Run ``todo`` on Dask, in this process (one worker) or in a pool of spawned processes."""
    if scheduler is not None:
        if todo:
            _run_on_dask(todo, fit, scheduler, finished)
    elif workers == 1:
        _init(fit)
        for c in todo:  # whole SUMO runs, one at a time in this process
            finished(_run_one(c))
    elif todo:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init, initargs=(fit,)
        ) as pool:
            pending: set[Future[dict[str, Any]]] = {pool.submit(_run_one, c) for c in todo}
            while pending:
                ready, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in ready:
                    finished(f.result())


def _rewrite_sorted(out: Path, rows: pd.DataFrame) -> None:
    """Rewrite the episodes file, and the identification file beside it, sorted: the same
    files for any worker count and order."""
    _sorted(rows).to_csv(out, index=False)
    if identification_path(out).exists():
        ident = pd.read_csv(identification_path(out), dtype={"situation": str})
        order = [*ORDER, "t_s", "history_s", "vehicle"]
        ident.sort_values(order, kind="mergesort").to_csv(identification_path(out), index=False)
