"""The whole study, simulated, through the platform's real components (``tdbm study simulate``).

1. **Traffic with types**: SUMO freeway traffic of the study's driver mix (all eight types,
   :data:`analysis.simulation.drivers.STUDY_MIX`, so raters see every behaviour the closed loop
   tests)
   (:func:`analysis.simulation.simulate_traffic`), written as NGSIM text plus ``.types.csv``;
2. **diverse clips** of it (:func:`renderer.clips.render_clips`, ``select="diverse"``), each
   carrying the paper's and the extended features in its manifest;
3. **the survey server**, ``tdbm serve`` in its own process on its own SQLite database
   (``DIR/study.db``) with the clips imported at start-up, serving on the port the command
   took before step 1 (``--port``, default any free one) and handed to :func:`run_study` as an
   open socket, so a port in use stops the study at once and no other program can take it
   meanwhile;
4. **style-perceiving raters** over HTTP (:func:`app.services.simulate.simulate_raters` with
   ``answer_from="type"``): answers come from each clip target's SUMO type and parameters
   through the perception model (:mod:`analysis.simulation.perception`), never from features;
5. **refits** through ``POST /api/v1/fits``, one per feature set: ``paper`` (the paper's
   feature lists) and ``extended`` (Lasso selection over the extended set at
   ``--extended-threshold``).

Writes ``DIR/fit_paper.json`` and ``DIR/fit_extended.json`` (the stored fit payloads, which
``tdbm navigate --model PATH`` and :func:`analysis.mapping.Fit.from_dict` read) and
``DIR/study.json`` (what was run and the fit ids). :func:`run_study` reports each step's outcome
through its ``progress`` callback instead of printing; the command prints them and the fit ids.

One ``--seed``, one study: the traffic, the clips and the raters' answers are seeded, the server
derives participant k's assignment seed and id from the seed and k (``TDBM_ASSIGNMENT_SEED``),
and the raters take the survey one after another, so every run stores the same responses and
makes the same fits (only ``created_at`` differs).
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from analysis.errors import DependencyError

if TYPE_CHECKING:
    import socket

    from analysis.tracks import Tracks
    from app.services.simulate import SimulationReport

__all__ = [
    "FIT_FILES",
    "RATE_TWINS",
    "Study",
    "StudySettings",
    "clip_identification",
    "run_study",
    "select_extended",
]


@dataclass(frozen=True)
class StudySettings:
    """What a simulated study is made of: ``tdbm study simulate``'s options (their defaults
    are the command's)."""

    minutes: float
    lanes: int
    demand_vphpl: float
    clips: int
    raters: int
    clips_per_participant: int
    attention_checks: int
    extended_threshold: float
    n_boot: int
    seed: int
    #: render processes (None: one per core)
    render_workers: int | None


@dataclass(frozen=True)
class Study:
    """What ``study.json`` holds (what was run, the fits and their ids), and where it is."""

    record: dict[str, Any]
    path: Path


#: Feature set -> file the study writes its fit to.
FIT_FILES = {"paper": "fit_paper.json", "extended": "fit_extended.json"}


#: Rate twins of the integral features: over clips of one length each is the other times a
#: constant, so a design holding both is rank deficient; the integral (the paper's key) stays.
RATE_TWINS = {"v_nei_rate": "v_nei", "s_center_rate": "s_center"}


def select_extended(
    lasso_log10_alpha: dict[str, dict[str, float | None]], threshold: float
) -> dict[str, list[str]]:
    """The extended fit's feature lists from the Lasso values of every extended feature.

    A feature joins a group (behaviour: the six behaviours, whose features also give S_TDBM;
    attention: the four attentions) when its largest log10 α over the group's targets reaches
    ``threshold`` (the rule of ``POST /api/v1/fits`` with a threshold); a rate twin is dropped
    when its integral is in (:data:`RATE_TWINS`). Features keep the extended set's order.
    """
    from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_SETS

    lists: dict[str, list[str]] = {}
    for group, targets in (("behavior", BEHAVIOR_KEYS), ("attention", ATTENTION_KEYS)):
        chosen = []
        for key in FEATURE_SETS["extended"]:
            values = [lasso_log10_alpha[t].get(key) for t in targets]
            best = max((v for v in values if v is not None), default=None)
            if best is not None and best >= threshold:
                chosen.append(key)
        lists[group] = [k for k in chosen if RATE_TWINS.get(k) not in chosen]
    return lists


def clip_identification(fit_path: Path, manifest: Path, types_path: Path) -> dict[str, Any]:
    """The AUC of the fit's risk weight separating the clips whose target is of a high-risk
    type from the others, on the study's own clips (in sample: the fit saw their ratings)."""
    import numpy as np
    import pandas as pd

    from analysis.mapping import Fit
    from analysis.navigation.identification import clip_auc
    from analysis.simulation import read_driver_types
    from analysis.simulation.drivers import HIGH_RISK_TYPES

    fit = Fit.from_dict(json.loads(fit_path.read_text()))
    clips = json.loads(manifest.read_text())["clips"]
    kinds = read_driver_types(types_path).set_index("vehicle_id")["driver_type"]
    features = pd.DataFrame([c["features"] for c in clips]).astype(float).fillna(np.nan)
    labels = [kinds.get(int(c["vehicle_id"])) in HIGH_RISK_TYPES for c in clips]
    return {
        "clip_auc": clip_auc(fit, features, labels),
        "clips": len(clips),
        "high_risk_clips": int(sum(labels)),
        "note": "in sample: the fit was made from these clips' ratings",
    }


@dataclass(frozen=True)
class _Traffic:
    """The study's simulated traffic: its tracks, the files written and what they hold."""

    tracks: Tracks
    tracks_file: Path
    types_file: Path
    counts: dict[str, int]
    simulator: dict[str, str]


#: Receives one line about a finished step.
Report = Callable[[str], None]


def _quiet(line: str) -> None:
    """The default report: nowhere."""


def _simulate_traffic(
    out: Path, *, minutes: float, lanes: int, demand_vphpl: float, seed: int, progress: Report
) -> _Traffic:
    """Step 1: SUMO traffic of the study's driver mix, as NGSIM text plus ``.types.csv``."""
    from analysis.simulation import FreewayLayout, parse_mix, simulate_traffic, write_traffic
    from analysis.simulation.drivers import STUDY_MIX

    result = simulate_traffic(
        minutes=minutes,
        layout=FreewayLayout(lanes=lanes),
        demand_vphpl=demand_vphpl,
        mix=parse_mix(STUDY_MIX),
        seed=seed,
    )
    simulator = {"sumo_release": result.sumo_release}
    tracks_file, types_file = write_traffic(
        result.tracks, result.vehicles, out / "traffic.txt.gz",
        meta={**simulator, "settings": {"minutes": minutes, "lanes": lanes,
                                        "demand_vphpl": demand_vphpl, "seed": seed}},
    )  # fmt: skip
    counts = result.vehicles["driver_type"].value_counts().sort_index().to_dict()
    progress(f"traffic: {result.tracks.n_vehicles} vehicles {counts} -> {tracks_file}")
    return _Traffic(result.tracks, tracks_file, types_file, counts, simulator)


def _render(
    tracks: Tracks, out: Path, *, clips: int, workers: int | None, seed: int, progress: Report
) -> Path:
    """Step 2: diverse clips of the traffic, each with its features in the manifest."""
    from renderer.clips import ClipsSettings, render_clips

    clips_dir = out / "clips"
    settings = ClipsSettings.of(n=clips, seconds=15.0, workers=workers, seed=seed)
    render_clips([tracks], clips_dir, settings)
    progress(f"clips: {clips} -> {clips_dir}")
    return clips_dir


def _server_environment(
    out: Path,
    clips_dir: Path,
    *,
    token: str,
    clips_per_participant: int,
    attention_checks: int,
    seed: int,
) -> dict[str, str]:
    """A fresh, migrated ``out/study.db`` and the server's environment on it."""
    from app.db import upgrade

    db_url = f"sqlite:///{(out / 'study.db').resolve()}"
    if (out / "study.db").exists():
        (out / "study.db").unlink()  # a rerun starts a fresh study, never mixes two
    upgrade(db_url)
    return {
        **os.environ,
        "TDBM_DATABASE_URL": db_url,
        "TDBM_ADMIN_TOKEN": token,
        "TDBM_CLIPS_DIR": str(clips_dir.resolve()),
        "TDBM_CLIPS_PER_PARTICIPANT": str(clips_per_participant),
        "TDBM_ATTENTION_CHECKS": str(attention_checks),
        # participant k's assignment seed and id follow from the study seed and k ...
        "TDBM_ASSIGNMENT_SEED": str(seed),
        # Every simulated rater arrives from 127.0.0.1: the per-address creation limit, meant
        # for strangers behind one address, would only slow the study down.
        "TDBM_CREATE_LIMIT": "100000/minute",
        # The study's own server runs one fit at a time for its one client. The 120 s cap on a
        # heavy request protects a shared server; here it only failed the study (503) when the
        # extended fit took longer on a machine busy with other simulations.
        "TDBM_HEAVY_TIMEOUT_S": "3600",
    }


def _start_server(
    sock: socket.socket, env: dict[str, str], log: IO[bytes]
) -> subprocess.Popen[bytes]:
    """Step 3: ``tdbm serve`` in its own process, serving on the inherited ``sock``."""
    port = int(sock.getsockname()[1])
    fd = sock.fileno()
    server = subprocess.Popen(
        [
            sys.executable, "-c", "from app.cli import main; main()",
            "serve", "--port", str(port), "--socket-fd", str(fd),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log,
        pass_fds=(fd,),
    )  # fmt: skip
    sock.close()  # the server process holds the port now
    return server


def _wait_for_server(url: str, server: subprocess.Popen[bytes]) -> None:
    from app.services.liveness import wait_until_up

    if not wait_until_up(url, timeout_s=120.0, process=server):
        if server.poll() is not None:
            raise DependencyError(
                f"the server exited with code {server.returncode} before answering"
            )
        raise DependencyError(f"the server at {url} did not answer within 120 s")


def _stop_server(server: subprocess.Popen[bytes]) -> None:
    server.terminate()
    try:
        server.wait(timeout=20)
    except subprocess.TimeoutExpired:
        server.kill()
        server.wait()


def _rate(
    url: str, *, token: str, raters: int, types_file: Path, seed: int, progress: Report
) -> SimulationReport:
    """Step 4: style-perceiving raters take the survey over HTTP, one after another."""
    from analysis.simulation import read_driver_types
    from app.services.simulate import simulate_raters

    report = simulate_raters(
        url,
        raters,
        admin_token=token,
        answer_from="type",
        types=read_driver_types(types_file),
        seed=seed,
        # ... and raters arrive one at a time, so k, the loads each one sees and hence
        # every assignment are the same on every run: one seed, one study, one fit
        workers=1,
    )
    progress(
        f"raters: {report.participants} participants stored {report.responses} responses "
        f"({report.completed} completed)"
    )
    return report


def _post_fit(url: str, token: str, body: dict[str, Any]) -> dict[str, Any]:
    import httpx

    auth = {"Authorization": f"Bearer {token}"}
    reply = httpx.post(f"{url}/api/v1/fits", json=body, headers=auth, timeout=600.0)
    if reply.status_code != 201:
        raise DependencyError(f"POST /api/v1/fits {body} -> {reply.status_code}: {reply.text}")
    return dict(reply.json())


def _fit_bodies(
    url: str, token: str, *, n_boot: int, seed: int, extended_threshold: float
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """The two fits' requests, and the probe fit the extended one's features come from."""
    # Stage 1 of the extended fit: the paper's lists on the extended set, for the Lasso
    # values of all its features (no bootstrap: only those values are used).
    probe = _post_fit(url, token, {"feature_set": "extended", "n_boot": 0, "seed": seed})
    lists = select_extended(probe["lasso_log10_alpha"], extended_threshold)
    bodies = {
        "paper": {"feature_set": "paper", "n_boot": n_boot, "seed": seed},
        "extended": {
            "feature_set": "extended",
            "behavior_features": lists["behavior"],
            "attention_features": lists["attention"],
            "n_boot": n_boot,
            "seed": seed,
        },
    }
    return bodies, probe


def _refit(
    url: str,
    token: str,
    out: Path,
    *,
    n_boot: int,
    seed: int,
    extended_threshold: float,
    simulator: dict[str, str],
    progress: Report,
) -> dict[str, Any]:
    """Step 5: the paper and the extended fit, each written to its file (:data:`FIT_FILES`)."""
    bodies, probe = _fit_bodies(
        url, token, n_boot=n_boot, seed=seed, extended_threshold=extended_threshold
    )
    fits: dict[str, Any] = {}
    for feature_set, body in bodies.items():
        fit = _post_fit(url, token, body)
        path = out / FIT_FILES[feature_set]
        # the §10 payload plus the simulator that made the rated traffic (loaders ignore it)
        path.write_text(json.dumps({**fit, "simulator": simulator}, indent=1, sort_keys=True))
        fits[feature_set] = {
            "id": fit["id"],
            "path": str(path),
            "request": body,
            "loco_mae_mean": sum(fit["loco_mae"].values()) / len(fit["loco_mae"]),
        }
        progress(
            f"fit {fit['id']} ({feature_set}): {fit['n_responses']} responses, behaviour "
            f"features {fit['behavior']['features']}, attention features "
            f"{fit['attention']['features']}, mean leave-one-clip-out MAE "
            f"{fits[feature_set]['loco_mae_mean']:.3f} -> {path}"
        )
    fits["extended"]["selection"] = {"threshold": extended_threshold, "probe_fit": probe["id"]}
    return fits


def _serve_rate_and_fit(
    sock: socket.socket,
    out: Path,
    clips_dir: Path,
    traffic: _Traffic,
    settings: StudySettings,
    progress: Report,
) -> tuple[SimulationReport, dict[str, Any]]:
    """Steps 3 to 5 against the study's own server, stopped whichever way they end."""
    token = secrets.token_urlsafe(32)
    url = f"http://127.0.0.1:{int(sock.getsockname()[1])}"
    seed = settings.seed
    env = _server_environment(
        out, clips_dir, token=token, clips_per_participant=settings.clips_per_participant,
        attention_checks=settings.attention_checks, seed=seed,
    )  # fmt: skip
    with (out / "server.log").open("wb") as log:
        server = _start_server(sock, env, log)
        try:
            _wait_for_server(url, server)
            report = _rate(
                url, token=token, raters=settings.raters, types_file=traffic.types_file,
                seed=seed, progress=progress,
            )  # fmt: skip
            fits = _refit(
                url, token, out, n_boot=settings.n_boot, seed=seed,
                extended_threshold=settings.extended_threshold,
                simulator=traffic.simulator, progress=progress,
            )  # fmt: skip
            for feature_set, entry in fits.items():
                entry["identification"] = clip_identification(
                    out / FIT_FILES[feature_set], clips_dir / "manifest.json", traffic.types_file
                )
        finally:
            _stop_server(server)
    return report, fits


def run_study(
    out: Path, settings: StudySettings, *, sock: socket.socket, progress: Report = _quiet
) -> Study:
    """Run the simulated study into ``out`` (module docstring) and write ``study.json``.

    ``sock`` is the listening socket the server process serves on (it inherits it), taken by
    the caller before any work: the port is this study's from then on, so the raters can
    only reach this study's server. ``progress`` gets a line per finished step.

    Raises :class:`~analysis.errors.DependencyError` when SUMO fails (``SimulationError``),
    the server refuses the raters (``RaterSimulationError``), or it exits, does not answer or
    refuses a fit.
    """
    out.mkdir(parents=True, exist_ok=True)
    s = settings
    traffic = _simulate_traffic(
        out, minutes=s.minutes, lanes=s.lanes, demand_vphpl=s.demand_vphpl, seed=s.seed,
        progress=progress,
    )  # fmt: skip
    clips_dir = _render(
        traffic.tracks, out, clips=s.clips, workers=s.render_workers, seed=s.seed,
        progress=progress,
    )  # fmt: skip
    report, fits = _serve_rate_and_fit(sock, out, clips_dir, traffic, s, progress)
    record = {
        "seed": s.seed,
        "simulator": traffic.simulator,
        "traffic": {
            "file": str(traffic.tracks_file),
            "types": str(traffic.types_file),
            "minutes": s.minutes,
            "lanes": s.lanes,
            "demand_vphpl": s.demand_vphpl,
            "driver_types": traffic.counts,
        },
        "clips": s.clips,
        "raters": s.raters,
        "clips_per_participant": s.clips_per_participant,
        "attention_checks": s.attention_checks,
        "responses": report.responses,
        "fits": fits,
    }
    path = out / "study.json"
    path.write_text(json.dumps(record, indent=1, sort_keys=True))
    return Study(record=record, path=path)
