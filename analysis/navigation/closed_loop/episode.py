"""One closed-loop episode, driven through :func:`analysis.simulation.run.run_scenario`.

The episode is a small state machine (``_Episode``, one method per phase) in
``run_scenario``'s ``on_step`` hook (called after every SUMO step and after the weaving
commands):

1. ``warmup``: the ambient traffic (Poisson flows of the default mix, seeded) runs.
2. ``insert``: the scene is placed (:func:`.scene.place_scene`); once SUMO has inserted every
   placed vehicle the ego is moved to its place relative to them.
3. ``settle``: one step later the ego's speed, pinned for the move, is handed back to SUMO.
4. ``preroll``: SUMO drives the ego (in its lane, capped at the desired speed) so that every
   neighbour has a history and the situation forms; the scene's script already runs.
5. ``control``: the planner drives the ego every step (:class:`.control.Controller`) and the
   metrics accumulate (:mod:`.metrics`).
6. ``done``: the remaining ``tail_s`` of SUMO time pass unmeasured.

``libsumo`` is imported only when an episode runs (the ``sim`` extra).
"""

from __future__ import annotations

import tempfile
import zlib
from collections.abc import Collection
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.errors import SimulationError
from analysis.navigation.closed_loop.config import EpisodeConfig, planner_config
from analysis.navigation.closed_loop.control import Controller, Frame, type_scores
from analysis.navigation.closed_loop.scene import (
    EGO_ID,
    SCRIPTED,
    Placement,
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
    from analysis.simulation import FreewayLayout
    from analysis.sumo_geometry import SumoRoad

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


@dataclass
class _Episode:
    """The state machine of one running episode (module docstring), one method per phase;
    :meth:`on_step` is ``run_scenario``'s hook and calls the method of the current phase."""

    cfg: EpisodeConfig
    ctl: Controller
    geometry: SumoRoad
    rng: np.random.Generator
    lane_width: float
    v_des: float
    dt: float
    phase: str = "warmup"
    #: steps waited for SUMO to insert the placed vehicles, and whether the stretch was
    #: cleared a second time
    wait: int = 0
    recleared: bool = False
    placement: Placement | None = None
    script: SceneScript | None = None
    preroll_end: float = 0.0

    @property
    def free(self) -> bool:
        """Free traffic (e): nothing is placed around the ego."""
        return self.cfg.situation == "e"

    @property
    def n_control(self) -> int:
        """Controlled steps."""
        return int(round(self.cfg.controlled_s / self.dt))

    def on_step(self, ls: Any, t: float) -> None:
        """After every SUMO step: the current phase's work (its method may move to the next)."""
        if self.phase == "done":
            return
        if self.phase == "warmup":
            self._warmup(ls, t)
            return
        present = set(ls.vehicle.getIDList())
        if self.phase == "insert":
            self._insert(ls, t, present)
            return
        if EGO_ID not in present:
            raise SimulationError(f"the ego left the simulation at t = {t:.1f} s")
        self.ctl.observe(ls, t)
        if self.phase == "settle":
            self._settle(ls, t)
            return
        assert self.script is not None
        self.script.update(ls, t, self.ctl.ego_state(), self.phase == "control")
        if self.phase == "preroll":
            self._preroll(ls, t)
        else:
            self._control(ls, t)

    def _warmup(self, ls: Any, t: float) -> None:
        """Ambient traffic only; at the end of the warm-up the scene is placed."""
        if t >= self.cfg.warmup_s - 1e-9:
            self.placement = place_scene(ls, self.cfg, self.rng)
            self.phase = "insert"

    def _insert(self, ls: Any, t: float, present: set[str]) -> None:
        """Wait until SUMO has inserted every placed vehicle, then start the scene's script
        and move the ego (and its companions) to their places."""
        assert self.placement is not None
        placed = self.placement.vehicles
        if not set(placed) <= present:
            self._wait_for_insertion(ls, placed, present)
            return
        cfg, ctl, sp = self.cfg, self.ctl, self.cfg.scene
        ctl.observe(ls, t)
        sc = SceneScript(
            cfg, self.rng, self.placement, ctl.vehicle_state, ctl.vehicle_y, self.lane_width
        )
        sc.after_insertion(ls, t, self.v_des)
        self.script = sc
        front = {v: ctl.vehicle_state(v)[0] for v in placed if v != EGO_ID}
        lengths = {v: ctl.sizes[v][0] for v in placed}
        if not self.free:  # in free traffic the ego stays where SUMO inserted it
            x = ego_place_x(cfg, self.rng, front, lengths, ctl.sizes[EGO_ID][0])
            move_ego(ls, x, cfg.ego_lane, ctl.sizes[EGO_ID][0], self.geometry)
            for vid, (vx, vlane) in companion_moves(cfg, self.rng, x, self.placement).items():
                move_ego(ls, vx, vlane, ctl.sizes[vid][0], self.geometry, vid=vid)
        ls.vehicle.setLaneChangeMode(EGO_ID, 0)
        # SUMO derives a moved vehicle's speed from the distance moved in the step: pin the
        # speed for that step, then hand it back to SUMO's car following, capped at the
        # desired speed (after a moveToXY SUMO no longer applies the lane's limit to it)
        ls.vehicle.setSpeed(EGO_ID, sp.ego_start_speed)
        ls.vehicle.setMaxSpeed(EGO_ID, self.v_des)
        self.phase = "settle"

    def _wait_for_insertion(self, ls: Any, placed: Collection[str], present: set[str]) -> None:
        """One more step without every placed vehicle; clear the stretch once more, and in
        the end give up."""
        cfg, sp = self.cfg, self.cfg.scene
        self.wait += 1
        if self.wait > sp.insert_wait_steps and not self.recleared:
            # SUMO waits until an insertion spot is safe; traffic flowing in from behind may
            # have filled the cleared stretch meanwhile: clear it once more and wait at most
            # what the tail leaves (the end time is fixed)
            clear_stretch(ls, with_clearance(cfg), keep=set(placed))
            self.recleared = True
            self.wait = sp.insert_wait_steps - int(round(cfg.tail_s / self.dt)) + 1
        elif self.wait > sp.insert_wait_steps:
            missing = sorted(set(placed) - present)
            raise SimulationError(
                f"SUMO could not insert {missing} (situation {cfg.situation}, seed {cfg.seed})"
            )

    def _settle(self, ls: Any, t: float) -> None:
        """The step after the move: SUMO's car following drives the ego again."""
        ls.vehicle.setSpeed(EGO_ID, -1)
        self.phase = "preroll"
        self.preroll_end = t + self.cfg.preroll_s

    def _preroll(self, ls: Any, t: float) -> None:
        """SUMO drives the ego until the pre-roll ends; then the planner takes over."""
        if t >= self.preroll_end - 1e-9:
            self.ctl.take_over(ls, t)
            self.phase = "control"
            self.ctl.step(ls, t)

    def _control(self, ls: Any, t: float) -> None:
        """The planner drives every step until the controlled time has run."""
        if self.ctl.k >= self.n_control:
            self.phase = "done"
            return
        self.ctl.step(ls, t)


def _layout(cfg: EpisodeConfig) -> FreewayLayout:
    """The episode's freeway: free traffic drives for longer, so its road must hold the whole
    drive at the ego's top speed."""
    from analysis.simulation import FreewayLayout

    top_speed = cfg.max_speed_factor * FreewayLayout().speed_limit
    reach_m = cfg.ego_x_m + (cfg.preroll_s + cfg.controlled_s + 10.0) * top_speed + 200.0
    free = cfg.situation == "e"
    length_m = max(cfg.road_length_m, reach_m) if free else cfg.road_length_m
    return FreewayLayout(lanes=cfg.lanes, length_m=length_m)


def _planner(
    cfg: EpisodeConfig, planner: PlannerConfig | None, layout: FreewayLayout
) -> PlannerConfig:
    """The policy's planner settings (:func:`planner_config`), the ego capped at the speed
    limit (+5 %), like AutonoVi's traffic rules."""
    pcfg = planner_config(cfg, planner)
    return replace(
        pcfg, bicycle=replace(pcfg.bicycle, max_speed=cfg.max_speed_factor * layout.speed_limit)
    )


def _end_s(cfg: EpisodeConfig, dt: float) -> float:
    """SUMO's end time [s]: warm-up, the insertion's longest wait, pre-roll, control, tail."""
    return (
        cfg.warmup_s
        + (cfg.scene.insert_wait_steps + 2) * dt
        + cfg.preroll_s
        + cfg.controlled_s
        + cfg.tail_s
    )


def _identification_rows(ctl: Controller) -> list[dict[str, Any]]:
    """The controller's identification records as rows, with each score's risk weight."""
    from analysis.navigation.costs import risk_weight

    return [
        {"t_s": t, "history_s": h, "vehicle": v, "s_tdbm": s, "rho": float(risk_weight(s)),
         "high_risk": hr}
        for t, h, v, s, hr in ctl.identification
    ]  # fmt: skip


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
    from analysis.simulation import write_scenario
    from analysis.simulation.run import run_scenario

    if fit is None:
        from analysis.mapping import paper_2018

        fit = paper_2018()
    from analysis.simulation.drivers import DEFAULT_MIX, STUDY_MIX

    free = cfg.situation == "e"
    layout = _layout(cfg)
    pcfg = _planner(cfg, planner, layout)
    sp = cfg.scene
    dt = 0.1
    end_s = _end_s(cfg, dt)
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
        episode = _Episode(cfg, ctl, files.geometry, rng, lane_width=lw, v_des=v_des, dt=dt)
        run_scenario(files, record_from_s=end_s - dt, record_to_s=end_s, on_step=episode.on_step)
    if ctl.k < episode.n_control:
        raise SimulationError(
            f"episode {cfg.situation}/{cfg.policy}/seed {cfg.seed}: only {ctl.k} of "
            f"{episode.n_control} controlled steps ran"
        )
    return EpisodeResult(
        config=cfg,
        metrics=ctl.metrics.result(),
        frames=ctl.frames,
        identification=_identification_rows(ctl),
    )
