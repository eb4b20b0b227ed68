"""``tdbm study simulate``: the whole study, simulated, through the platform's real components.

1. **Traffic with types**: SUMO freeway traffic of the study's driver mix (all eight types,
   :data:`analysis.simulation.drivers.STUDY_MIX`, so raters see every behaviour the closed loop
   tests)
   (:func:`analysis.simulation.simulate_traffic`), written as NGSIM text plus ``.types.csv``;
2. **diverse clips** of it (:func:`renderer.clips.render_clips`, ``select="diverse"``), each
   carrying the paper's and the extended features in its manifest;
3. **the survey server**, ``tdbm serve`` in its own process on its own SQLite database
   (``DIR/study.db``) with the clips imported at start-up, serving on the port the command
   took before step 1 (``--port``, default any free one) and handed over as an open socket, so
   a port in use stops the study at once and no other program can take it meanwhile;
4. **style-perceiving raters** over HTTP (:func:`app.services.simulate.simulate_raters` with
   ``answer_from="type"``): answers come from each clip target's SUMO type and parameters
   through the perception model (:mod:`analysis.simulation.perception`), never from features;
5. **refits** through ``POST /api/v1/fits``, one per feature set: ``paper`` (the paper's
   feature lists) and ``extended`` (Lasso selection over the extended set at
   ``--extended-threshold``).

Writes ``DIR/fit_paper.json`` and ``DIR/fit_extended.json`` (the stored fit payloads, which
``tdbm navigate --model PATH`` and :func:`analysis.mapping.Fit.from_dict` read) and
``DIR/study.json`` (what was run and the fit ids), and prints the fit ids.

One ``--seed``, one study: the traffic, the clips and the raters' answers are seeded, the server
derives participant k's assignment seed and id from the seed and k (``TDBM_ASSIGNMENT_SEED``),
and the raters take the survey one after another, so every run stores the same responses and
makes the same fits (only ``created_at`` differs).
"""

from __future__ import annotations

import json
import os
import secrets
import socket
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from app.commands.common import cli_errors, fail, listen_or_fail, wait_until_up

__all__ = ["register", "FIT_FILES"]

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


def run_study(
    out: Path,
    *,
    minutes: float,
    lanes: int,
    demand_vphpl: float,
    clips: int,
    raters: int,
    clips_per_participant: int,
    attention_checks: int,
    extended_threshold: float,
    n_boot: int,
    seed: int,
    render_workers: int | None,
    sock: socket.socket,
) -> dict[str, Any]:
    """Run the simulated study into ``out`` (module docstring); returns ``study.json``'s dict.

    ``sock`` is the listening socket the server process serves on (it inherits it), taken by
    the command before any work: the port is this study's from then on, so the raters can
    only reach this study's server."""
    import httpx

    from analysis.simulation import (
        FreewayLayout,
        parse_mix,
        read_driver_types,
        simulate_traffic,
        write_traffic,
    )
    from analysis.simulation.drivers import STUDY_MIX
    from app.db import upgrade
    from app.services.simulate import simulate_raters
    from renderer.clips import ClipsSettings, render_clips

    out.mkdir(parents=True, exist_ok=True)
    traffic_file = out / "traffic.txt.gz"
    result = simulate_traffic(
        minutes=minutes,
        layout=FreewayLayout(lanes=lanes),
        demand_vphpl=demand_vphpl,
        mix=parse_mix(STUDY_MIX),
        seed=seed,
    )
    simulator = {"sumo_release": result.sumo_release}
    tracks_file, types_file = write_traffic(
        result.tracks, result.vehicles, traffic_file,
        meta={**simulator, "settings": {"minutes": minutes, "lanes": lanes,
                                        "demand_vphpl": demand_vphpl, "seed": seed}},
    )  # fmt: skip
    counts = result.vehicles["driver_type"].value_counts().sort_index().to_dict()
    typer.echo(f"traffic: {result.tracks.n_vehicles} vehicles {counts} -> {tracks_file}")

    clips_dir = out / "clips"
    render_clips(
        [result.tracks],
        clips_dir,
        ClipsSettings.of(n=clips, seconds=15.0, workers=render_workers, seed=seed),
    )
    typer.echo(f"clips: {clips} -> {clips_dir}")

    db_url = f"sqlite:///{(out / 'study.db').resolve()}"
    if (out / "study.db").exists():
        (out / "study.db").unlink()  # a rerun starts a fresh study, never mixes two
    upgrade(db_url)
    token = secrets.token_urlsafe(32)
    port = int(sock.getsockname()[1])
    url = f"http://127.0.0.1:{port}"
    env = {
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
    log = (out / "server.log").open("wb")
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
    try:
        if not wait_until_up(url, timeout_s=120.0, process=server):
            if server.poll() is not None:
                fail(
                    f"study: the server exited with code {server.returncode} before answering",
                    code=1,
                )
            fail(f"study: the server at {url} did not answer within 120 s", code=1)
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
        typer.echo(
            f"raters: {report.participants} participants stored {report.responses} responses "
            f"({report.completed} completed)"
        )
        auth = {"Authorization": f"Bearer {token}"}
        fits: dict[str, Any] = {}

        def post_fit(body: dict[str, Any]) -> dict[str, Any]:
            reply = httpx.post(f"{url}/api/v1/fits", json=body, headers=auth, timeout=600.0)
            if reply.status_code != 201:
                fail(
                    f"study: POST /api/v1/fits {body} -> {reply.status_code}: {reply.text}", code=1
                )
            return dict(reply.json())

        # Stage 1 of the extended fit: the paper's lists on the extended set, for the Lasso
        # values of all its features (no bootstrap: only those values are used).
        probe = post_fit({"feature_set": "extended", "n_boot": 0, "seed": seed})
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
        for feature_set, body in bodies.items():
            fit = post_fit(body)
            path = out / FIT_FILES[feature_set]
            # the §10 payload plus the simulator that made the rated traffic (loaders ignore it)
            path.write_text(json.dumps({**fit, "simulator": simulator}, indent=1, sort_keys=True))
            fits[feature_set] = {
                "id": fit["id"],
                "path": str(path),
                "request": body,
                "loco_mae_mean": sum(fit["loco_mae"].values()) / len(fit["loco_mae"]),
            }
            typer.echo(
                f"fit {fit['id']} ({feature_set}): {fit['n_responses']} responses, behaviour "
                f"features {fit['behavior']['features']}, attention features "
                f"{fit['attention']['features']}, mean leave-one-clip-out MAE "
                f"{fits[feature_set]['loco_mae_mean']:.3f} -> {path}"
            )
        fits["extended"]["selection"] = {"threshold": extended_threshold, "probe_fit": probe["id"]}
        for feature_set, entry in fits.items():
            entry["identification"] = clip_identification(
                out / FIT_FILES[feature_set], clips_dir / "manifest.json", types_file
            )
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log.close()
    study = {
        "seed": seed,
        "simulator": simulator,
        "traffic": {
            "file": str(tracks_file),
            "types": str(types_file),
            "minutes": minutes,
            "lanes": lanes,
            "demand_vphpl": demand_vphpl,
            "driver_types": counts,
        },
        "clips": clips,
        "raters": raters,
        "clips_per_participant": clips_per_participant,
        "attention_checks": attention_checks,
        "responses": report.responses,
        "fits": fits,
    }
    (out / "study.json").write_text(json.dumps(study, indent=1, sort_keys=True))
    return study


def register(cli: typer.Typer) -> None:
    study = typer.Typer(help="Simulated studies through the platform's real components.")
    cli.add_typer(study, name="study")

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
        from analysis.simulation import SimulationError as TrafficError
        from app.services.simulate import RaterSimulationError as RaterError

        # The port before the traffic and the clips: a taken one stops the study at once.
        sock = listen_or_fail("127.0.0.1", port)
        with sock, cli_errors():
            try:
                done = run_study(
                    out,
                    minutes=minutes,
                    lanes=lanes,
                    demand_vphpl=demand,
                    clips=clips,
                    raters=raters,
                    clips_per_participant=clips_per_participant,
                    attention_checks=attention_checks,
                    extended_threshold=extended_threshold,
                    n_boot=n_boot,
                    seed=seed,
                    render_workers=workers,
                    sock=sock,
                )
            except (TrafficError, RaterError) as exc:
                fail(f"study: {exc}", code=1)
        ids = " ".join(f"{k}={v['id']}" for k, v in done["fits"].items())
        typer.echo(f"fit ids: {ids}")
