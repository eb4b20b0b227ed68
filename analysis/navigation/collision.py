"""Neighbour prediction (constant velocity, or constant observed acceleration down to a stop)
and collision elimination of candidates.

Vehicles are rectangles (length along the heading, width across) grown by a safety margin.
The ego rectangle is rotated by its heading along the candidate; its axis-aligned extent
``L/2·|cos psi| + W/2·|sin psi|`` (along x) and ``L/2·|sin psi| + W/2·|cos psi|`` (along y) is a
conservative bound of the rotated box, so the test never misses an overlap. Neighbours keep their
given heading (0 = along the lane). The overlap test is :func:`analysis.geometry.boxes_overlap`,
which the 2-D interaction features share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.geometry import boxes_overlap

__all__ = [
    "CollisionParams",
    "Predicted",
    "predict_constant_acceleration",
    "predict_constant_velocity",
    "first_collision",
]


@dataclass(frozen=True)
class CollisionParams:
    """Safety margins added to the rectangles.

    Attributes
    ----------
    margin_long : float
        Added to each half-length sum [m] (bumper-to-bumper clearance demanded).
    margin_lat : float
        Added to each half-width sum [m].
    headway_s : float
        Extra clearance to vehicles *ahead* of the ego, ``headway_s × ego speed`` [s]: the
        time gap AutonoVi's control obstacles keep. It ramps in linearly over ``headway_ramp_s``
        so that a car that is already too close (a cut-in) leaves the braking candidates
        collision-free rather than eliminating every candidate at t = 0.
    headway_ramp_s : float
        [s].
    """

    margin_long: float = 1.0
    margin_lat: float = 0.3
    headway_s: float = 0.5
    headway_ramp_s: float = 1.5


@dataclass(frozen=True)
class Predicted:
    """Predicted neighbours.

    Attributes
    ----------
    x, y : ndarray of shape (N, T + 1)
        Centre positions [m] at ``0, dt, ..., T·dt``.
    length, width : ndarray of shape (N,)
        [m].
    speed : ndarray of shape (N, T + 1)
        Speed along the heading [m/s].
    vy : ndarray of shape (N, T + 1)
        Lateral velocity [m/s] (``+y``: to the right).
    heading : ndarray of shape (N,)
        [rad].
    """

    x: np.ndarray
    y: np.ndarray
    length: np.ndarray
    width: np.ndarray
    speed: np.ndarray
    vy: np.ndarray
    heading: np.ndarray

    def subset(self, keep: np.ndarray) -> Predicted:
        return Predicted(
            x=self.x[keep], y=self.y[keep], length=self.length[keep], width=self.width[keep],
            speed=self.speed[keep], vy=self.vy[keep], heading=self.heading[keep],
        )  # fmt: skip


def predict_constant_velocity(
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    heading: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    *,
    n_steps: int,
    dt: float,
) -> Predicted:
    """Positions of ``N`` neighbours over ``n_steps`` steps of ``dt`` [s] at constant velocity.

    ``x, y`` [m], ``speed`` [m/s], ``heading`` [rad], ``length, width`` [m], all shape (N,).
    """
    zero = np.zeros(np.shape(speed))
    return predict_constant_acceleration(
        x, y, speed, heading, zero, length, width, n_steps=n_steps, dt=dt
    )


def predict_constant_acceleration(
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    heading: np.ndarray,
    accel: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    *,
    n_steps: int,
    dt: float,
) -> Predicted:
    """``N`` neighbours along their heading at a constant acceleration ``accel`` [m/s²]; a
    braking car stops and stays stopped (it does not reverse). Other arguments as
    :func:`predict_constant_velocity`."""
    t = np.arange(n_steps + 1) * dt
    v0 = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)[:, None]
    a = np.asarray(accel, dtype=np.float64)[:, None]
    heading = np.asarray(heading, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(a < 0, -v0 / np.where(a < 0, a, -1.0), np.inf)
    tt = np.minimum(t[None, :], t_stop)
    s = v0 * tt + 0.5 * a * tt**2  # distance along the heading [m]
    v = np.maximum(v0 + a * tt, 0.0)
    c, sn = np.cos(heading)[:, None], np.sin(heading)[:, None]
    return Predicted(
        x=np.asarray(x, dtype=np.float64)[:, None] + c * s,
        y=np.asarray(y, dtype=np.float64)[:, None] + sn * s,
        length=np.asarray(length, dtype=np.float64),
        width=np.asarray(width, dtype=np.float64),
        speed=v,
        vy=sn * v,
        heading=heading,
    )


def first_collision(
    ex: np.ndarray,
    ey: np.ndarray,
    epsi: np.ndarray,
    ego_length: float,
    ego_width: float,
    nbrs: Predicted,
    *,
    params: CollisionParams = CollisionParams(),
    ev: np.ndarray | None = None,
    dt: float = 0.1,
) -> np.ndarray:
    """Index of the first step at which each candidate overlaps a neighbour, or -1.

    Parameters
    ----------
    ex, ey, epsi : ndarray of shape (K, T + 1)
        Ego centre [m] and heading [rad] along each candidate.
    ego_length, ego_width : float
        [m].
    nbrs : Predicted
        Neighbours over the same instants.
    ev : ndarray of shape (K, T + 1), optional
        Ego speed [m/s], for the headway clearance (none without it).
    dt : float
        Step [s].

    Returns
    -------
    ndarray of int, shape (K,)
        First overlapping step (0 = already overlapping now), -1 where collision-free.
    """
    k, steps = ex.shape
    if nbrs.x.shape[0] == 0:
        return np.full(k, -1, dtype=np.int64)
    # Cheap prefilter on (N, T+1): a neighbour can only hit a candidate if, at some step, it is
    # within reach of the box spanning every candidate's ego position. Usually few are.
    reach_max = 0.5 * (ego_length + ego_width) + nbrs.length.max() / 2 + params.margin_long
    if ev is not None and params.headway_s > 0:
        reach_max += params.headway_s * float(ev.max())
    reach_lat = 0.5 * (ego_length + ego_width) + nbrs.width.max() / 2 + params.margin_lat
    near = (
        (nbrs.x >= ex.min(axis=0) - reach_max)
        & (nbrs.x <= ex.max(axis=0) + reach_max)
        & (nbrs.y >= ey.min(axis=0) - reach_lat)
        & (nbrs.y <= ey.max(axis=0) + reach_lat)
    ).any(axis=1)
    if not near.any():
        return np.full(k, -1, dtype=np.int64)
    if not near.all():
        nbrs = nbrs.subset(near)
    c, s = np.abs(np.cos(epsi)), np.abs(np.sin(epsi))
    half_x = 0.5 * (ego_length * c + ego_width * s)  # (K, T+1)
    half_y = 0.5 * (ego_length * s + ego_width * c)
    reach_x = half_x[:, None, :] + (0.5 * nbrs.length + params.margin_long)[None, :, None]
    reach_y = half_y[:, None, :] + (0.5 * nbrs.width + params.margin_lat)[None, :, None]
    hit = boxes_overlap(
        nbrs.x[None, :, :] - ex[:, None, :], nbrs.y[None, :, :] - ey[:, None, :], reach_x, reach_y
    )
    if params.headway_s > 0 and ev is not None:
        t = np.arange(steps) * dt
        ramp = np.minimum(1.0, t / params.headway_ramp_s) if params.headway_ramp_s > 0 else 1.0
        extra = (params.headway_s * ev * ramp)[:, None, :]  # (K, 1, T+1)
        dx = nbrs.x[None, :, :] - ex[:, None, :]
        ahead_hit = (
            (dx > 0)
            & (dx < reach_x + extra)
            & (np.abs(nbrs.y[None, :, :] - ey[:, None, :]) < reach_y)
        )
        hit |= ahead_hit
    any_hit = np.any(hit, axis=1)  # (K, T+1)
    return np.where(any_hit.any(axis=1), any_hit.argmax(axis=1), -1)
