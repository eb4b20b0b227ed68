"""Run the freeway in SUMO (in-process ``libsumo``) and record the section as canonical tracks.

Every step (0.1 s) the position, heading, speed and acceleration of every vehicle are read
through libsumo subscriptions; rows whose front bumper lies inside the section
``0 <= x <= length`` and whose time is inside the recording window are kept, then converted
to the road frame by :func:`analysis.sumo_geometry.sumo_to_road` in one vectorised call.

``preceding``/``following`` are derived like NGSIM's: the nearest recorded vehicle ahead /
behind in the same lane in the same frame (0 = none), so vehicles outside the section do not
count. ``vehicle_id`` numbers vehicles 1, 2, ... in the order SUMO inserts them; ``frame`` is
``t / step`` with ``t`` SUMO's label of the state (the time the step started, as in SUMO's FCD
output), so a vehicle departing at ``t`` appears first in frame ``t / step``.

Every step, after SUMO's own step, the weaving controller commands the weaving vehicles and the
behaviour controller (:mod:`analysis.simulation.behaviours`) the surging, brake-checking and
lane-switching ones, wherever the run is (sample traffic, study clips, closed loop).

``libsumo`` is imported inside the functions so that importing :mod:`analysis.simulation`
never needs SUMO (the committed sample is read without it).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.simulation.behaviours import BehaviourController, StepController
from analysis.simulation.drivers import DEFAULT_MIX, DRIVER_TYPES, EGO_TYPE, Weave
from analysis.simulation.release import sumo_release
from analysis.simulation.scenario import (
    FreewayLayout,
    ScenarioFiles,
    SimulationError,
    write_scenario,
)
from analysis.sumo_geometry import same_lane_neighbours, sumo_to_road
from analysis.tracks import CANONICAL_COLUMNS, Tracks, from_frame

__all__ = [
    "SimulationResult",
    "WeavingController",
    "run_scenario",
    "simulate_traffic",
]

#: Correlation time of the weaving noise (an Ornstein-Uhlenbeck process) [s].
WEAVE_NOISE_TIME_S = 1.0


@dataclass(frozen=True)
class SimulationResult:
    """Recorded tracks and, per vehicle, its driver type and SUMO parameters.

    Attributes
    ----------
    tracks : Tracks
        Canonical tracks of the vehicles inside the section (``source`` = the sumocfg path).
    vehicles : DataFrame
        One row per recorded vehicle: ``vehicle_id``, ``sumo_id``, ``driver_type``,
        ``depart_s``, then the type's parameters (:meth:`DriverType.as_record`) and, for
        weaving vehicles, their drawn ``weave_period_s`` and ``weave_phase_rad``.
    sumo_release : str
        The SUMO release that ran it (:func:`analysis.simulation.release.sumo_release`).
    """

    tracks: Tracks
    vehicles: pd.DataFrame
    sumo_release: str


class WeavingController(StepController):
    """Commands in-lane weaving of vehicles whose type has a :class:`Weave`.

    Each weaving vehicle gets, from ``numpy.random.default_rng([seed, number])``, a period drawn
    uniformly in ``weave.period_s`` and a phase in [0, 2 pi); its wanted offset from the lane
    centre is ``A sin(2 pi t / P + phase) + e(t)`` with ``e`` an Ornstein-Uhlenbeck process of
    standard deviation ``weave.noise_m`` and correlation time 1 s. Every step the controller asks
    SUMO to move by the difference (``vehicle.changeSublane``); SUMO's sublane model carries it
    out within ``maxSpeedLat``. Works with ``libsumo`` and ``traci`` alike (same API).
    Parameters: :class:`~analysis.simulation.behaviours.StepController`.
    """

    def __init__(self, sumo: Any, *, seed: int, step_s: float) -> None:
        super().__init__(sumo, seed=seed, step_s=step_s)
        self._decay = math.exp(-self.step_s / WEAVE_NOISE_TIME_S)
        # keeps the stationary standard deviation of the noise equal to weave.noise_m
        self._kick = math.sqrt(1.0 - self._decay**2)
        self._state: dict[str, tuple[Weave, float, float, float, np.random.Generator]] = {}
        self.drawn: dict[str, tuple[float, float]] = {}

    def add(self, sumo_id: str, number: int, weave: Weave) -> None:
        """Start weaving vehicle ``sumo_id`` (``number``: its insertion number, seeds its rng)."""
        rng = np.random.default_rng([self.seed, int(number)])
        period = float(rng.uniform(*weave.period_s))
        phase = float(rng.uniform(0.0, 2.0 * math.pi))
        noise0 = float(rng.normal(0.0, weave.noise_m))
        self._state[sumo_id] = (weave, period, phase, noise0, rng)
        self.drawn[sumo_id] = (period, phase)

    def update(self, time_s: float, present: set[str]) -> None:
        """Command every weaving vehicle still in ``present`` for the next step at ``time_s``."""
        gone = [v for v in self._state if v not in present]
        for v in gone:
            del self._state[v]
        # one command per weaving vehicle per step: the SUMO API takes vehicles one at a time
        for v, (weave, period, phase, noise, rng) in self._state.items():
            noise = noise * self._decay + weave.noise_m * self._kick * float(rng.normal())
            self._state[v] = (weave, period, phase, noise, rng)
            want = weave.amplitude_m * math.sin(2.0 * math.pi * time_s / period + phase) + noise
            now = self.sumo.vehicle.getLateralLanePosition(v)
            self.sumo.vehicle.changeSublane(v, want - now)


def _import_libsumo() -> Any:
    try:
        import libsumo
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise SimulationError(
            f"libsumo is not importable ({err}); install the `sim` extra (pip install -e '.[sim]')"
        ) from None
    return libsumo


def run_scenario(
    files: ScenarioFiles,
    *,
    record_from_s: float,
    record_to_s: float,
    progress: Callable[[float], None] | None = None,
    on_step: Callable[[Any, float], None] | None = None,
) -> SimulationResult:
    """Run a written scenario in libsumo and record the section between two times.

    Parameters
    ----------
    files : ScenarioFiles
        From :func:`analysis.simulation.scenario.write_scenario`.
    record_from_s, record_to_s : float
        Recording window ``[record_from_s, record_to_s)`` [s]; before it is warm-up (the
        section fills). Frames are ``t / step``.
    progress : callable, optional
        Called with the fraction done (0..1) now and then.
    on_step : callable, optional
        ``on_step(libsumo, t)`` after every step (state labelled ``t`` [s]) and after the
        weaving commands: a hook for an external controller (an ego vehicle driven by a
        planner) to read the state and command vehicles for the next step. Its exceptions
        propagate unchanged.

    Raises
    ------
    InputError
        If the recording window is not inside ``[0, files.end_s]``.
    SimulationError
        If libsumo is missing, SUMO fails, or nothing was recorded.
    """
    if not 0 <= record_from_s < record_to_s <= files.end_s:
        raise InputError(
            f"need 0 <= record_from_s < record_to_s <= end_s={files.end_s}; "
            f"got {record_from_s}, {record_to_s}"
        )
    ls = _import_libsumo()
    release = sumo_release()  # refuses a mix of two releases before anything runs
    try:
        ls.start([
            "sumo", "-c", str(files.config), "--seed", str(files.seed),
            "--no-step-log", "true", "--no-warnings", "true",
        ])  # fmt: skip
    except Exception as err:  # libsumo raises its own TraCIException / FatalSumoError
        raise SimulationError(f"SUMO failed to start on {files.config}: {err}") from None
    recorder = _Recorder(ls, files)
    n_steps = int(round(record_to_s / files.step_s))
    try:
        for step in range(n_steps):
            recording = step * files.step_s >= record_from_s - 1e-9
            recorder.step(step, record=recording, on_step=on_step)
            # reported from the recording window on (the warm-up goes unreported)
            if recording and progress is not None and step % 100 == 0:
                progress((step + 1) / n_steps)
    except (ls.TraCIException, ls.FatalTraCIError) as err:
        raise SimulationError(f"SUMO failed while running {files.config}: {err}") from None
    finally:
        ls.close()
    if not recorder.cols["num"]:
        raise SimulationError(
            f"no vehicle was recorded in {files.config} between {record_from_s} s and "
            f"{record_to_s} s; raise the demand or the duration"
        )
    return SimulationResult(
        tracks=recorder.tracks(), vehicles=recorder.vehicles(), sumo_release=release
    )


class _Recorder:
    """One run's state: steps SUMO, starts the controllers on each departing vehicle, and
    collects the rows inside the section as plain lists (converted once, at the end)."""

    def __init__(self, ls: Any, files: ScenarioFiles) -> None:
        from libsumo import constants as tc

        self.ls, self.tc, self.files = ls, tc, files
        self.vars = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION)
        self.types = {**DRIVER_TYPES, EGO_TYPE.name: EGO_TYPE}
        self.weaver = WeavingController(ls, seed=files.seed, step_s=files.step_s)
        self.behaviours = BehaviourController(ls, seed=files.seed, step_s=files.step_s)
        self.numbers: dict[str, int] = {}
        #: per SUMO id: type, departure [s], length, width, drawn speed factor
        self.info: dict[str, tuple[str, float, float, float, float]] = {}
        self.cols: dict[str, list[float]] = {
            k: [] for k in ("num", "frame", "X", "Y", "a", "v", "acc")
        }

    def step(
        self, step: int, *, record: bool, on_step: Callable[[Any, float], None] | None
    ) -> None:
        """One SUMO step, the controllers' commands, then (when ``record``) the section's rows."""
        ls = self.ls
        # SUMO labels the state after a step with the time the step started (as its FCD
        # output and departure times do): frame = that time / step
        ls.simulationStep()
        t = step * self.files.step_s
        for v in ls.simulation.getDepartedIDList():
            self._depart(v, t)
        results = ls.vehicle.getAllSubscriptionResults()
        self.weaver.update(t, set(results))
        self.behaviours.update(t, set(results))
        if on_step is not None:
            on_step(ls, t)
        if record:
            self._record(step, results)

    def _depart(self, v: str, t: float) -> None:
        ls = self.ls
        self.numbers[v] = len(self.numbers) + 1
        tname = ls.vehicle.getTypeID(v)
        self.info[v] = (
            tname,
            t,
            ls.vehicle.getLength(v),
            ls.vehicle.getWidth(v),
            ls.vehicle.getSpeedFactor(v),
        )
        ls.vehicle.subscribe(v, self.vars)
        weave = self.types[tname].weave if tname in self.types else None
        if weave is not None:
            self.weaver.add(v, self.numbers[v], weave)
        if tname in self.types:
            self.behaviours.add(v, self.numbers[v], self.types[tname], t)

    def _record(self, step: int, results: Mapping[str, Any]) -> None:
        tc, cols, g = self.tc, self.cols, self.files.geometry
        ux, uy = g.direction
        length_m = self.files.layout.length_m
        # the API hands vehicles over one dict at a time; collect plain lists, convert once
        for v, r in results.items():
            x, y = r[tc.VAR_POSITION]
            if 0.0 <= (x - g.origin_x) * ux + (y - g.origin_y) * uy <= length_m:
                cols["num"].append(self.numbers[v])
                cols["frame"].append(step)
                cols["X"].append(x)
                cols["Y"].append(y)
                cols["a"].append(r[tc.VAR_ANGLE])
                cols["v"].append(r[tc.VAR_SPEED])
                cols["acc"].append(r[tc.VAR_ACCELERATION])

    def _by_number(self) -> dict[int, str]:
        return {self.numbers[v]: v for v in self.numbers}

    def tracks(self) -> Tracks:
        """The recorded rows as canonical tracks in the road frame."""
        files, cols, by_number = self.files, self.cols, self._by_number()
        num = np.asarray(cols["num"], dtype=np.int64)
        lengths = np.array([self.info[by_number[k]][2] for k in range(1, len(self.numbers) + 1)])
        widths = np.array([self.info[by_number[k]][3] for k in range(1, len(self.numbers) + 1)])
        x_road, y_road, lane = sumo_to_road(
            np.asarray(cols["X"]),
            np.asarray(cols["Y"]),
            np.asarray(cols["a"]),
            lengths[num - 1],
            files.geometry,
        )
        df = pd.DataFrame(
            {
                "vehicle_id": num,
                "frame": np.asarray(cols["frame"], dtype=np.int64),
                "x": x_road,
                "y": y_road,
                "speed": np.asarray(cols["v"]),
                "accel": np.asarray(cols["acc"]),
                "lane": lane,
                "length": lengths[num - 1],
                "width": widths[num - 1],
            }
        )
        df["preceding"], df["following"] = same_lane_neighbours(df)
        return from_frame(
            df[list(CANONICAL_COLUMNS)],
            fps=1.0 / files.step_s,
            source=str(files.config),
            meta={"generator": "analysis.simulation", "seed": files.seed},
        )

    def vehicles(self) -> pd.DataFrame:
        """One row per recorded vehicle (see :class:`SimulationResult`)."""
        by_number, types = self._by_number(), self.types
        rows = []
        for k in np.unique(np.asarray(self.cols["num"], dtype=np.int64)):
            sid = by_number[int(k)]
            tname, depart, _, _, drawn_factor = self.info[sid]
            rec: dict[str, object] = {
                "vehicle_id": int(k),
                "sumo_id": sid,
                "driver_type": tname,
                "depart_s": round(depart, 3),
            }
            rec.update(types[tname].as_record() if tname in types else {})
            rec["speed_factor_drawn"] = round(drawn_factor, 4)
            period, phase = self.weaver.drawn.get(sid, (0.0, 0.0))
            rec["weave_period_s"] = round(period, 4)
            rec["weave_phase_rad"] = round(phase, 4)
            rows.append(rec)
        return pd.DataFrame(rows).drop(columns=["name"], errors="ignore")


def simulate_traffic(
    *,
    minutes: float = 5.0,
    layout: FreewayLayout = FreewayLayout(),
    demand_vphpl: float = 800.0,
    mix: str | Mapping[str, float] = DEFAULT_MIX,
    seed: int = 0,
    warmup_s: float = 60.0,
    lateral_resolution_m: float = 0.8,
    workdir: str | Path | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimulationResult:
    """Build the freeway, simulate ``warmup_s + 60 minutes`` and record the last ``minutes``.

    Parameters
    ----------
    minutes : float
        Recorded duration [min].
    layout : FreewayLayout
    demand_vphpl : float
        Demand per through lane [veh/h/lane].
    mix : str or mapping
        Driver-type shares (see :func:`analysis.simulation.drivers.parse_mix`).
    seed : int
        SUMO seed and the weaving rng seed.
    warmup_s : float
        Unrecorded time first, so the section is full when recording starts [s].
    lateral_resolution_m : float
        Sublane width [m].
    workdir : path, optional
        Where the SUMO files go; a temporary folder (deleted afterwards) when None.
    """
    if not minutes > 0:
        raise InputError(f"`minutes` must be > 0; got {minutes}")
    if not warmup_s >= 0:
        raise InputError(f"`warmup_s` must be >= 0; got {warmup_s}")
    end_s = warmup_s + 60.0 * minutes
    with tempfile.TemporaryDirectory(prefix="tdbm-sumo-") as tmp:
        files = write_scenario(
            workdir if workdir is not None else tmp,
            layout=layout,
            demand_vphpl=demand_vphpl,
            mix=mix,
            end_s=end_s,
            seed=seed,
            lateral_resolution_m=lateral_resolution_m,
        )
        return run_scenario(files, record_from_s=warmup_s, record_to_s=end_s, progress=progress)
