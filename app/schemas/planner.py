"""Request bodies of the planner API (DESIGN §10): a scene, or a batch of scenes.

Unknown keys are ignored and non-finite numbers refused; ranges and size limits
(:data:`LIMITS`) are checked here, so what fails is a 422 whose ``loc`` names the field. The
checks that need several fields (the ego on the road, candidate lengths against the horizon)
are the scene's :meth:`SceneIn._consistent`; what only evaluation can tell is
:mod:`app.services.planner`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from analysis.errors import PayloadError
from analysis.keys import FEATURE_SETS
from analysis.road import DEFAULT_LANE_WIDTH, DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH, Road
from app.schemas.survey import JsonInt

__all__ = [
    "LIMITS",
    "BatchIn",
    "CandidateIn",
    "EgoIn",
    "Limits",
    "NeighborIn",
    "RoadIn",
    "SceneIn",
    "ScoresIn",
]


@dataclass(frozen=True)
class Limits:
    """Request size limits (each answered with 422 naming it; the work budget with 413)."""

    neighbors: int = 200
    candidates: int = 2000
    history_points: int = 600
    scenes: int = 20
    horizon_s: float = 10.0
    #: candidates × neighbours × steps summed over a request (≈ 8 ns each: ≤ 0.2 s of work).
    work: int = 25_000_000


LIMITS = Limits()


class _Model(BaseModel):
    model_config = ConfigDict(extra="ignore", allow_inf_nan=False)


class RoadIn(_Model):
    lanes: int = Field(ge=1, le=12)
    lane_width: float = Field(DEFAULT_LANE_WIDTH, ge=2.0, le=6.0)
    speed_limit: float | None = Field(None, gt=0, le=100, description="[m/s]")
    route_lane: int | None = Field(None, ge=1, le=12)


class EgoIn(_Model):
    x: float = Field(ge=-1e6, le=1e6, description="[m] centre along the road")
    y: float = Field(ge=-50, le=100, description="[m] centre from the left edge")
    speed: float = Field(ge=0, le=100, description="[m/s]")
    heading: float = Field(0.0, ge=-math.pi / 2, le=math.pi / 2, description="[rad]")
    lane: int | None = Field(None, ge=1, le=12)
    accel: float = Field(0.0, ge=-20, le=20)
    steer: float = Field(0.0, ge=-1, le=1)
    desired_speed: float | None = Field(None, gt=0, le=100)
    length: float = Field(DEFAULT_VEHICLE_LENGTH, gt=0, le=30)
    width: float = Field(DEFAULT_VEHICLE_WIDTH, gt=0, le=5)
    history: list[tuple[float, float, float, float]] | None = Field(
        None,
        max_length=LIMITS.history_points,
        description="the ego's own recent rows [t s, x m (front bumper), y m, speed m/s], on the "
        "neighbours' clock: with it, a neighbour following the ego has the ego as its leader",
    )

    @field_validator("history")
    @classmethod
    def _history_increasing(cls, v: list[tuple[float, ...]] | None) -> Any:
        return _check_history(v)


def _check_history(v: list[tuple[float, ...]] | None) -> Any:
    if v is not None:
        if len(v) < 2:
            raise PayloadError("history needs at least 2 rows [t, x, y, speed]")
        t = np.array([r[0] for r in v])
        if not (np.diff(t) > 1e-3).all():
            raise PayloadError("history times must increase (by more than 1 ms)")
    return v


class ScoresIn(_Model):
    s_tdbm: float = Field(ge=-100, le=100)
    following: float = Field(ge=-10, le=10)
    preceding: float = Field(ge=-10, le=10)
    adjacent: float = Field(ge=-10, le=10)
    far: float = Field(ge=-10, le=10)


class NeighborIn(_Model):
    id: str | JsonInt = Field(description="any id, echoed back as a string")
    x: float = Field(ge=-1e6, le=1e6)
    y: float = Field(ge=-100, le=150)
    speed: float = Field(ge=0, le=100)
    heading: float = Field(0.0, ge=-math.pi, le=math.pi)
    lane: int | None = None
    length: float = Field(DEFAULT_VEHICLE_LENGTH, gt=0, le=30)
    width: float = Field(DEFAULT_VEHICLE_WIDTH, gt=0, le=5)
    scores: ScoresIn | None = None
    features: dict[str, float | None] | None = None
    history: list[tuple[float, float, float, float]] | None = Field(
        None,
        max_length=LIMITS.history_points,
        description="rows [t s, x m (front bumper), y m, speed m/s]",
    )
    accel: float | None = Field(
        None, ge=-20, le=20, description="[m/s²]; null: observed from the history, else 0"
    )

    @field_validator("id")
    @classmethod
    def _id_short(cls, v: str | int) -> str | int:
        if len(str(v)) > 64:
            raise PayloadError("id must be at most 64 characters")
        return v

    @field_validator("features")
    @classmethod
    def _known_features(cls, v: dict[str, float | None] | None) -> dict[str, float | None] | None:
        if v is not None:
            known = FEATURE_SETS["extended"]
            unknown = sorted(set(v) - set(known))
            if unknown:
                raise PayloadError(f"unknown feature key(s) {unknown}; expected {list(known)}")
        return v

    @field_validator("history")
    @classmethod
    def _history_increasing(cls, v: list[tuple[float, ...]] | None) -> Any:
        return _check_history(v)


class CandidateIn(_Model):
    id: str | JsonInt
    steer: list[float] = Field(description="[rad] per step")
    accel: list[float] = Field(description="[m/s²] per step")


class SceneIn(_Model):
    road: RoadIn
    ego: EgoIn
    neighbors: list[NeighborIn] = Field(default_factory=list, max_length=LIMITS.neighbors)
    # JsonInt: a fit id is an integer in JSON Schema's sense (3 or 3.0), never true or "3.5".
    model: str | JsonInt = "paper-2018"
    cost: Literal["tdbm", "autonovi", "both"] = "both"
    horizon_s: float = Field(3.0, gt=0, le=LIMITS.horizon_s)
    dt: float = Field(0.1, ge=0.02, le=0.5)
    candidates: list[CandidateIn] | None = Field(None, min_length=1, max_length=LIMITS.candidates)

    @model_validator(mode="after")
    def _consistent(self) -> SceneIn:
        width = self.road.lanes * self.road.lane_width
        if not 0 <= self.ego.y <= width:
            raise PayloadError(f"ego.y = {self.ego.y} m is off the road [0, {width:g}] m")
        if self.ego.lane is not None:
            if self.ego.lane > self.road.lanes:
                raise PayloadError(f"ego.lane {self.ego.lane} > road.lanes {self.road.lanes}")
            road = Road(lanes=self.road.lanes, lane_width=self.road.lane_width)
            off = abs(self.ego.y - float(road.lane_centre(self.ego.lane)))
            if off > self.road.lane_width:
                raise PayloadError(f"ego.lane {self.ego.lane} is more than a lane from ego.y")
        if self.road.route_lane is not None and self.road.route_lane > self.road.lanes:
            raise PayloadError(f"road.route_lane {self.road.route_lane} > road.lanes")
        steps = round(self.horizon_s / self.dt)
        if steps < 1:
            raise PayloadError("horizon_s must be at least one dt")
        for i, c in enumerate(self.candidates or []):
            if len(c.steer) != steps or len(c.accel) != steps:
                raise PayloadError(
                    f"candidates[{i}]: steer and accel need horizon_s/dt = {steps} values each; "
                    f"got {len(c.steer)} and {len(c.accel)}"
                )
        return self


class BatchIn(_Model):
    scenes: list[SceneIn] = Field(min_length=1, max_length=LIMITS.scenes)
