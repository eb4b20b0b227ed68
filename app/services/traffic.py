"""Sample traffic of known driver types: simulated in SUMO, written in NGSIM format.

What ``tdbm simulate-traffic`` does, without the printing: the command parses its options, calls
:func:`simulate_sample_traffic` and prints the :class:`TrafficRun` it returns. pandas and SUMO
load inside the function, so importing this module costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from analysis.simulation import FreewayLayout

__all__ = ["TrafficRun", "simulate_sample_traffic"]


@dataclass(frozen=True)
class TrafficRun:
    """What a simulation wrote: the tracks and types files and what they hold."""

    tracks_file: Path
    types_file: Path
    n_vehicles: int
    n_rows: int
    sumo_release: str
    #: vehicles per driver type, in the types' sorted order
    counts: dict[str, int]


def simulate_sample_traffic(
    *,
    out: Path,
    minutes: float,
    layout: FreewayLayout,
    demand_vphpl: float,
    mix: Mapping[str, float],
    seed: int,
    warmup_s: float,
    lateral_resolution_m: float,
    workdir: Path | None,
    progress: Callable[[float], None] | None = None,
) -> TrafficRun:
    """Simulate ``minutes`` of traffic and write it to ``out`` (plus ``.types.csv`` and
    ``.meta.json``, which records the SUMO release and these settings).

    ``progress`` receives the simulated fraction (0..1) as the simulation advances.
    """
    from analysis.simulation import simulate_traffic, write_traffic

    result = simulate_traffic(
        minutes=minutes, layout=layout, demand_vphpl=demand_vphpl, mix=mix, seed=seed,
        warmup_s=warmup_s, lateral_resolution_m=lateral_resolution_m, workdir=workdir,
        progress=progress,
    )  # fmt: skip
    meta: dict[str, Any] = {
        "sumo_release": result.sumo_release,
        "settings": {
            "minutes": minutes, "lanes": layout.lanes, "length_m": layout.length_m,
            "mix": dict(mix), "demand_vphpl": demand_vphpl, "seed": seed,
            "on_ramp": layout.on_ramp, "warmup_s": warmup_s,
            "lateral_resolution_m": lateral_resolution_m,
        },
    }  # fmt: skip
    tracks_file, types_file = write_traffic(result.tracks, result.vehicles, out, meta=meta)
    counts = result.vehicles["driver_type"].value_counts().sort_index()
    return TrafficRun(
        tracks_file=tracks_file,
        types_file=types_file,
        n_vehicles=result.tracks.n_vehicles,
        n_rows=len(result.tracks),
        sumo_release=result.sumo_release,
        counts={str(k): int(v) for k, v in counts.items()},
    )
