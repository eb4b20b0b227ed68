"""One closed-loop episode, driven through :func:`analysis.simulation.run.run_scenario`.

The episode is a small state machine in ``run_scenario``'s ``on_step`` hook (called after
every SUMO step and after the weaving commands):

1. ``warmup``: the ambient traffic (Poisson flows of the default mix, seeded) runs.
2. ``insert``: the scene is placed (:func:`.scene.place_scene`); once SUMO has inserted every
   placed vehicle the ego is moved to its place relative to them.
3. ``preroll``: SUMO drives the ego (in its lane, capped at the desired speed) so that every
   neighbour has a history and the situation forms; the scene's script already runs.
4. ``control``: the planner drives the ego every step (:class:`.control.Controller`) and the
   metrics accumulate (:mod:`.metrics`).
5. ``done``: the remaining ``tail_s`` of SUMO time pass unmeasured.

``libsumo`` is imported only when an episode runs (the ``sim`` extra).
"""

from __future__ import annotations

import tempfile
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.navigation.closed_loop.config import EpisodeConfig, planner_config
from analysis.navigation.closed_loop.control import Controller, Frame, type_scores
from analysis.navigation.closed_loop.scene import (
    EGO_ID,
    SCRIPTED,
    SceneScript,
    clear_stretch,
    companion_moves,
    ego_place_x,
    move_ego,
    place_scene,
    with_clearance,
)
from analysis.navigation.planner import PlannerConfig, PlannerRoad

if TYPE_CHECKING:
    from analysis.mapping import Fit

__all__ = ["EpisodeResult", "run_episode"]


@dataclass
class EpisodeResult:
    """Metrics of one episode (``metrics``) and, when recorded, its frames; with
    ``config.identify``, the identification rows (``t_s``, ``history_s``, ``vehicle``,
    ``s_tdbm``, ``rho``, ``high_risk``)."""

    config: EpisodeConfig
    metrics: dict[str, float]
    frames: list[Frame] = field(default_factory=list)
    identification: list[dict[str, Any]] = field(default_factory=list)


def _situation_code(situation: str) -> int:
    # a scripted situation: its letter's code (the draws of the scripts as they always were);
    # the placement-only situations and stress: a checksum of the name
    script = SCRIPTED.get(situation)
    return ord(script) if script else zlib.crc32(situation.encode())


def run_episode(
    cfg: EpisodeConfig,
    *,
    fit: Fit | None = None,
    workdir: str | Path | None = None,
    planner: PlannerConfig | None = None,
) -> EpisodeResult:
    """Run one episode in libsumo and measure it (see the module docstring).

    Parameters
    ----------
    cfg : EpisodeConfig
    fit : analysis.mapping.Fit, optional
        Model of ``tdbm-online`` and ``tdbm-oracle``; default ``paper_2018()``.
    workdir : path, optional
        Where the scenario files are written (a temporary folder when None).
    planner : PlannerConfig, optional
        Base planner settings; the policy's weights are put on top (:func:`planner_config`).

    Raises
    ------
    analysis.simulation.SimulationError
        When SUMO is missing or fails, the scene could not be placed or the ego left the road.
    """
    from analysis.simulation import FreewayLayout, SimulationError, write_scenario
    from analysis.simulation.run import run_scenario

    if fit is None:
        from analysis.mapping import paper_2018

        fit = paper_2018()
    from analysis.simulation.drivers import DEFAULT_MIX, STUDY_MIX

    free = cfg.situation == "e"
    controlled_s = cfg.controlled_s
    # free traffic drives for longer: the road must hold the whole drive at the ego's top speed
    top_speed = cfg.max_speed_factor * FreewayLayout().speed_limit
    reach_m = cfg.ego_x_m + (cfg.preroll_s + controlled_s + 10.0) * top_speed + 200.0
    length_m = max(cfg.road_length_m, reach_m) if free else cfg.road_length_m
    layout = FreewayLayout(lanes=cfg.lanes, length_m=length_m)
    pcfg = planner_config(cfg, planner)
    # the ego keeps to the speed limit (+5 %), like AutonoVi's traffic rules
    pcfg = replace(
        pcfg, bicycle=replace(pcfg.bicycle, max_speed=cfg.max_speed_factor * layout.speed_limit)
    )
    sp = cfg.scene
    dt = 0.1
    end_s = (
        cfg.warmup_s + (sp.insert_wait_steps + 2) * dt + cfg.preroll_s + controlled_s + cfg.tail_s
    )
    if cfg.scores == "by-type" or cfg.record:
        # the per-type scores may need a SUMO run of their own: before this one starts
        # (libsumo runs one simulation per process)
        type_scores(fit)
    with tempfile.TemporaryDirectory(prefix="tdbm-episode-") as tmp:
        files = write_scenario(
            Path(workdir if workdir is not None else tmp)
            / f"{cfg.situation}-{cfg.policy}-seed{cfg.seed}",
            layout=layout,
            demand_vphpl=sp.e_demand_vphpl if free else cfg.demand_vphpl,
            mix=dict(STUDY_MIX if free else DEFAULT_MIX),
            end_s=end_s,
            seed=cfg.seed,
            step_s=dt,
        )
        lw = layout.lane_width
        road = PlannerRoad(lanes=cfg.lanes, lane_width=lw, speed_limit=layout.speed_limit)
        v_des = layout.speed_limit
        rng = np.random.default_rng([cfg.seed, _situation_code(cfg.situation)])
        ctl = Controller(cfg, pcfg, files.geometry, road, fit, dt, v_des)
        n_control = int(round(controlled_s / dt))
        state: dict[str, Any] = {"phase": "warmup", "wait": 0}
        script: list[SceneScript] = []

        def on_step(ls: Any, t: float) -> None:
            phase = state["phase"]
            if phase == "done":
                return
            if phase == "warmup":
                if t >= cfg.warmup_s - 1e-9:
                    state["placement"] = place_scene(ls, cfg, rng)
                    state["phase"] = "insert"
                return
            present = set(ls.vehicle.getIDList())
            if phase == "insert":
                placed = state["placement"].vehicles
                if not set(placed) <= present:
                    state["wait"] += 1
                    if state["wait"] > sp.insert_wait_steps and not state.get("recleared"):
                        # SUMO waits until an insertion spot is safe; traffic flowing in from
                        # behind may have filled the cleared stretch meanwhile: clear it once
                        # more and wait at most what the tail leaves (the end time is fixed)
                        clear_stretch(ls, with_clearance(cfg), keep=set(placed))
                        state["recleared"] = True
                        state["wait"] = sp.insert_wait_steps - int(round(cfg.tail_s / dt)) + 1
                    elif state["wait"] > sp.insert_wait_steps:
                        missing = sorted(set(placed) - present)
                        raise SimulationError(
                            f"SUMO could not insert {missing} (situation {cfg.situation}, "
                            f"seed {cfg.seed})"
                        )
                    return
                ctl.observe(ls, t)
                sc = SceneScript(cfg, rng, state["placement"], ctl.vehicle_state, ctl.vehicle_y, lw)
                sc.after_insertion(ls, t, v_des)
                script.append(sc)
                front = {v: ctl.vehicle_state(v)[0] for v in placed if v != EGO_ID}
                lengths = {v: ctl.sizes[v][0] for v in placed}
                if not free:  # in free traffic the ego stays where SUMO inserted it
                    x = ego_place_x(cfg, rng, front, lengths, ctl.sizes[EGO_ID][0])
                    move_ego(ls, x, cfg.ego_lane, ctl.sizes[EGO_ID][0], files.geometry)
                    for vid, (vx, vlane) in companion_moves(
                        cfg, rng, x, state["placement"]
                    ).items():
                        move_ego(ls, vx, vlane, ctl.sizes[vid][0], files.geometry, vid=vid)
                ls.vehicle.setLaneChangeMode(EGO_ID, 0)
                # SUMO derives a moved vehicle's speed from the distance moved in the step:
                # pin the speed for that step, then hand it back to SUMO's car following,
                # capped at the desired speed (after a moveToXY SUMO no longer applies the
                # lane's limit to it)
                ls.vehicle.setSpeed(EGO_ID, sp.ego_start_speed)
                ls.vehicle.setMaxSpeed(EGO_ID, v_des)
                state["phase"] = "settle"
                return
            if EGO_ID not in present:
                raise SimulationError(f"the ego left the simulation at t = {t:.1f} s")
            ctl.observe(ls, t)
            if phase == "settle":
                ls.vehicle.setSpeed(EGO_ID, -1)
                state["phase"] = "preroll"
                state["preroll_end"] = t + cfg.preroll_s
                return
            sc = script[0]
            control = phase == "control"
            sc.update(ls, t, ctl.ego_state(), control)
            if phase == "preroll":
                if t >= state["preroll_end"] - 1e-9:
                    ctl.take_over(ls, t)
                    state["phase"] = "control"
                    ctl.step(ls, t)
                return
            if ctl.k >= n_control:
                state["phase"] = "done"
                return
            ctl.step(ls, t)

        run_scenario(files, record_from_s=end_s - dt, record_to_s=end_s, on_step=on_step)
    if ctl.k < n_control:
        raise SimulationError(
            f"episode {cfg.situation}/{cfg.policy}/seed {cfg.seed}: only {ctl.k} of "
            f"{n_control} controlled steps ran"
        )
    from analysis.navigation.costs import risk_weight

    ident = [
        {"t_s": t, "history_s": h, "vehicle": v, "s_tdbm": s, "rho": float(risk_weight(s)),
         "high_risk": hr}
        for t, h, v, s, hr in ctl.identification
    ]  # fmt: skip
    return EpisodeResult(
        config=cfg, metrics=ctl.metrics.result(), frames=ctl.frames, identification=ident
    )
