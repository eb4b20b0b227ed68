"""How a simulated rater perceives a SUMO driver: style from the driver's type and parameters.

Simulated raters that answer from a feature model can only ever confirm that model. Raters who
answer from the *ground truth* of a clip's target car (its SUMO driver type and the parameters
in ``*.types.csv``) test whether the features carry what people react to. This module is that
ground truth's perception model; it never reads a trajectory, a feature or a fitted model.

**Latent style.** Each driver has two latent dimensions (unitless, about −2…2):

- ``aggression``: how pushy the driving is (short headway, high desired speed, assertive lane
  changes); high for aggressive drivers, low for timid ones;
- ``erratic``: how unpredictable it is (weaving, drifting, random braking); high for weaving
  drivers.

Each type has a base style (:attr:`PerceptionModel.base_style`), stated per behaviour:

===============  ===========  =========  ==================================================
type             aggression   erratic    why
===============  ===========  =========  ==================================================
aggressive       1.6          0.4        tailgates, speeds, forces lane changes
weaving          0.1          1.6        drifts side to side: unpredictable, not pushy
careful          −0.3         −0.4       SUMO's ordinary driver
timid            −1.5         −0.3       hangs back, slow
tailgater        1.5          0.1        sits on the bumper of whoever is ahead: pushy, steady
cutter           1.8          0.7        forces into small gaps and brakes: the most hostile
brake_checker    1.2          1.4        surges, slows and brakes at a close follower
lane_switcher    0.6          1.5        changes lanes back and forth: unpredictable
===============  ===========  =========  ==================================================

and the driver's own
parameters shift it away from its type's nominal values (:data:`analysis.simulation.drivers.
DRIVER_TYPES`), so two drivers of one type are not perceived as identical:

    aggression += k_tau · ln(τ_type / τ) + k_speed · (speed_factor_drawn − speed_factor_type) / 0.1
    erratic    += k_weave · (weave_amplitude_m − amplitude_type) / 0.7 + k_sigma · (σ − σ_type)

(``speed_factor_drawn`` is the vehicle's own draw from its type's distribution.)

**Expected ratings.** Each of the ten rated quantities is a linear read-out of the style,
``r = intercept + w_aggression · aggression + w_erratic · erratic``
(:attr:`PerceptionModel.loadings`): aggressive, reckless and threatening rise with both
dimensions; careful, cautious and timid fall with aggression (timid falls most); attention rises
with both, most for ``preceding`` (someone pushing from behind) and ``adjacent`` (a weaver
beside you). The loadings are choices, stated here, not fits.

**Raters** (:func:`draw_raters`) differ as survey respondents do:

- a bias on each scale (acquiescence: some agree with every adjective), ``N(0, bias_sd)``;
- scale use: a multiplier of the expected rating's deviation from the scale's centre,
  log-normal with ``scale_use_sd`` (extreme vs. moderate responders);
- noise ``N(0, noise_sd)`` on every answer;
- a share of inattentive raters (``inattentive_share``) who answer uniformly at random and
  fail the instructed-response attention checks with probability ``inattentive_check_fail``.

Answers are rounded and clipped to the scales (−3…3 behaviours, −2…2 attention).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TypeVar

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.keys import (
    ATTENTION_KEYS,
    BEHAVIOR_KEYS,
    BEHAVIOR_RANGE,
    RATING_KEYS,
    RATING_RANGES,
)
from analysis.simulation.drivers import DRIVER_TYPES

__all__ = [
    "RATING_KEYS",
    "PerceptionModel",
    "Rater",
    "answer",
    "draw_raters",
    "expected_ratings",
    "latent_style",
]

STYLE_KEYS: tuple[str, str] = ("aggression", "erratic")
_LOW = np.array([RATING_RANGES[k][0] for k in RATING_KEYS], dtype=float)
_HIGH = np.array([RATING_RANGES[k][1] for k in RATING_KEYS], dtype=float)
T = TypeVar("T")
#: Columns of ``*.types.csv`` the model reads (and nothing else).
TYPE_COLUMNS: tuple[str, ...] = (
    "vehicle_id",
    "driver_type",
    "tau",
    "sigma",
    "speed_factor_drawn",
    "weave_amplitude_m",
)


def _frozen(d: dict[str, T]) -> Mapping[str, T]:
    return MappingProxyType(d)


@dataclass(frozen=True)
class PerceptionModel:
    """The perception model's numbers (see the module docstring)."""

    #: (aggression, erratic) of each driver type at its nominal parameters.
    base_style: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: _frozen(
            {
                "aggressive": (1.6, 0.4),
                "weaving": (0.1, 1.6),
                "careful": (-0.3, -0.4),
                "timid": (-1.5, -0.3),
                "tailgater": (1.5, 0.1),
                "cutter": (1.8, 0.7),
                "brake_checker": (1.2, 1.4),
                "lane_switcher": (0.6, 1.5),
            }
        )
    )
    k_tau: float = 1.0  # per unit of ln(τ_type / τ): halving the headway adds 0.69
    k_speed: float = 0.4  # per 0.1 of desired-speed factor above the type's
    k_weave: float = 0.8  # per 0.7 m of weave amplitude above the type's
    k_sigma: float = 1.0  # per unit of SUMO's driver imperfection σ above the type's
    #: rated quantity -> (intercept, w_aggression, w_erratic), on the scale's own units.
    loadings: Mapping[str, tuple[float, float, float]] = field(
        default_factory=lambda: _frozen(
            {
                "aggressive": (-0.5, 1.5, 0.4),
                "reckless": (-0.7, 0.9, 1.0),
                "threatening": (-0.7, 1.1, 0.7),
                "careful": (0.6, -1.0, -0.9),
                "cautious": (0.3, -1.2, -0.5),
                "timid": (-0.4, -1.3, -0.1),
                "following": (0.0, 0.5, 0.8),
                "preceding": (0.0, 1.0, 0.3),
                "adjacent": (0.0, 0.4, 0.9),
                "far": (-0.8, 0.3, 0.4),
            }
        )
    )
    bias_sd: float = 0.3
    scale_use_sd: float = 0.25
    noise_sd: float = 0.8
    inattentive_share: float = 0.1
    inattentive_check_fail: float = 0.8

    def __post_init__(self) -> None:
        missing = set(RATING_KEYS) - set(self.loadings)
        if missing:
            raise InputError(f"PerceptionModel.loadings lacks {sorted(missing)}")
        for name in ("bias_sd", "scale_use_sd", "noise_sd"):
            if getattr(self, name) < 0:
                raise InputError(f"PerceptionModel.{name} must be >= 0; got {getattr(self, name)}")
        for name in ("inattentive_share", "inattentive_check_fail"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(
                    f"PerceptionModel.{name} must be in [0, 1]; got {getattr(self, name)}"
                )


def _nominal(driver_type: str, attribute: str) -> float:
    t = DRIVER_TYPES[driver_type]
    if attribute == "weave_amplitude_m":
        return 0.0 if t.weave is None else t.weave.amplitude_m
    return float(getattr(t, attribute))


def latent_style(types: pd.DataFrame, model: PerceptionModel | None = None) -> pd.DataFrame:
    """Latent (aggression, erratic) of each driver of a ``*.types.csv`` table.

    Parameters
    ----------
    types : DataFrame
        Rows of ``*.types.csv`` (:func:`analysis.simulation.read_driver_types`); the columns
        :data:`TYPE_COLUMNS` are read, nothing else.
    model : PerceptionModel, optional

    Returns
    -------
    DataFrame indexed by ``vehicle_id`` with columns ``aggression`` and ``erratic``.

    Raises
    ------
    InputError
        If a column is missing, a driver type has no base style, or a parameter is not finite.
    """
    model = model or PerceptionModel()
    missing = [c for c in TYPE_COLUMNS if c not in types.columns]
    if missing:
        raise InputError(f"the driver-types table lacks the columns {missing}")
    unknown = sorted(set(types["driver_type"]) - set(model.base_style))
    if unknown:
        raise InputError(
            f"no perceived style for driver types {unknown}; known: {sorted(model.base_style)}"
        )
    params = types[list(TYPE_COLUMNS[2:])].to_numpy(dtype=float)
    bad = ~np.isfinite(params)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise InputError(
            f"driver-types table: {TYPE_COLUMNS[2 + col]} of vehicle "
            f"{types['vehicle_id'].iloc[row]} is not a finite number"
        )
    kinds = types["driver_type"].to_numpy()

    def nominal(attr: str) -> np.ndarray:
        return np.array([_nominal(k, attr) for k in kinds])

    tau, sigma, speed, weave = params.T
    base = np.array([model.base_style[k] for k in kinds], dtype=float).reshape(-1, 2)
    aggression = (
        base[:, 0]
        + model.k_tau * np.log(nominal("tau") / tau)
        + model.k_speed * (speed - nominal("speed_factor")) / 0.1
    )
    erratic = (
        base[:, 1]
        + model.k_weave * (weave - nominal("weave_amplitude_m")) / 0.7
        + model.k_sigma * (sigma - nominal("sigma"))
    )
    return pd.DataFrame(
        {"aggression": aggression, "erratic": erratic},
        index=pd.Index(types["vehicle_id"].to_numpy(), name="vehicle_id"),
    )


def expected_ratings(types: pd.DataFrame, model: PerceptionModel | None = None) -> pd.DataFrame:
    """Noise-free ratings of an average attentive rater per driver (unrounded, unclipped).

    Returns a DataFrame indexed by ``vehicle_id`` with the columns :data:`RATING_KEYS`.
    """
    model = model or PerceptionModel()
    style = latent_style(types, model)
    w = np.array([model.loadings[k] for k in RATING_KEYS])  # (10, 3)
    values = w[:, 0] + style.to_numpy() @ w[:, 1:].T
    return pd.DataFrame(values, index=style.index, columns=RATING_KEYS)


@dataclass(frozen=True)
class Rater:
    """One simulated participant's response style."""

    index: int
    inattentive: bool
    behavior_bias: float
    attention_bias: float
    scale_use: float


def draw_raters(n: int, *, seed: int, model: PerceptionModel | None = None) -> list[Rater]:
    """``n`` raters; rater ``i``'s style comes from ``default_rng([seed, i, 0])`` alone, so
    adding raters never changes the earlier ones."""
    model = model or PerceptionModel()
    raters = []
    for i in range(n):
        rng = np.random.default_rng([seed, i, 0])
        raters.append(
            Rater(
                index=i,
                inattentive=bool(rng.random() < model.inattentive_share),
                behavior_bias=float(rng.normal(0.0, model.bias_sd)),
                attention_bias=float(rng.normal(0.0, model.bias_sd)),
                scale_use=float(np.exp(rng.normal(0.0, model.scale_use_sd))),
            )
        )
    return raters


def answer(
    rater: Rater,
    expected: np.ndarray,
    rng: np.random.Generator,
    *,
    instructed_value: int | None = None,
    model: PerceptionModel | None = None,
) -> tuple[np.ndarray, int | None]:
    """One rater's answers to one clip, and its answer to the clip's attention check.

    Parameters
    ----------
    rater : Rater
    expected : array of shape (10,)
        :func:`expected_ratings` of the clip's target, in :data:`RATING_KEYS` order.
    rng : Generator
        The rater's own stream (draws: 10 noise values, then the check).
    instructed_value : int, optional
        The value the clip's attention check instructs; None when the clip has no check.

    Returns
    -------
    (ratings, check_answer) : int array of shape (10,) on the scales, int or None
    """
    model = model or PerceptionModel()
    if rater.inattentive:
        ratings = rng.integers(_LOW.astype(int), _HIGH.astype(int) + 1)
        check = None
        if instructed_value is not None:
            fail = rng.random() < model.inattentive_check_fail
            low, high = BEHAVIOR_RANGE  # the check is an agreement item
            others = [v for v in range(low, high + 1) if v != instructed_value]
            check = int(rng.choice(others)) if fail else int(instructed_value)
        return ratings.astype(int), check
    bias = np.array(
        [rater.behavior_bias] * len(BEHAVIOR_KEYS) + [rater.attention_bias] * len(ATTENTION_KEYS)
    )
    noisy = rater.scale_use * expected + bias + rng.normal(0.0, model.noise_sd, len(expected))
    ratings = np.clip(np.rint(noisy), _LOW, _HIGH).astype(int)
    return ratings, (None if instructed_value is None else int(instructed_value))
