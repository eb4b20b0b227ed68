"""Kinematic bicycle model, vectorised over many candidate control sequences.

Road frame of DESIGN §3: ``x`` [m] along travel, ``y`` [m] lateral from the left edge, so ``+y``
points to the driver's right. Heading ``psi`` [rad] is 0 along ``+x`` and grows toward ``+y``;
a positive steering angle turns toward ``+y`` (to the right, toward higher lane numbers).

The model is the rear-axle kinematic bicycle (Rajamani, *Vehicle Dynamics and Control*, §2.2)::

    x' = v cos(psi),  y' = v sin(psi),  psi' = v tan(delta) / L,  v' = a

with the reference point taken as the vehicle centre: on a freeway headings stay below ~0.1 rad,
where the rear-axle/centre offset moves the lateral position by less than ``L/2 · sin(psi)``
≈ 0.15 m, well inside the collision margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BicycleParams", "Rollout", "rollout", "saturated_speed", "steering_for_path"]


@dataclass(frozen=True)
class BicycleParams:
    """Vehicle constants of the kinematic bicycle.

    Attributes
    ----------
    wheelbase : float
        ``L`` [m], axle to axle (a mid-size car: 2.8 m).
    max_steer : float
        Steering limit [rad]; candidates beyond it are infeasible.
    max_speed : float
        Speed cap [m/s]; the rollout saturates at it.
    max_lateral_accel : float
        ``v² tan(delta) / L`` limit [m/s²] (comfort/friction); beyond it a candidate is infeasible.
    """

    wheelbase: float = 2.8
    max_steer: float = 0.5
    max_speed: float = 45.0
    max_lateral_accel: float = 4.0


@dataclass(frozen=True)
class Rollout:
    """States of ``K`` candidates at ``T + 1`` instants ``0, dt, ..., T·dt``.

    Attributes
    ----------
    x, y : ndarray of shape (K, T + 1)
        Position [m].
    psi : ndarray of shape (K, T + 1)
        Heading [rad].
    v : ndarray of shape (K, T + 1)
        Speed [m/s].
    steer : ndarray of shape (K, T)
        Steering applied over each step [rad].
    accel : ndarray of shape (K, T)
        Longitudinal acceleration actually achieved over each step [m/s²] (after saturation).
    dt : float
        Step [s].
    """

    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    steer: np.ndarray
    accel: np.ndarray
    dt: float


def saturated_speed(v0: float, accel: np.ndarray, dt: float, v_max: float) -> np.ndarray:
    """Speeds ``v_k = max(0, v_{k-1} + a_k dt)`` without a Python loop over steps.

    A running sum floored at zero is the discrete Skorokhod reflection of the free sum ``S``:
    ``v_k = S_k - min(0, min_{j<=k} S_j)``, exact for any sign pattern of ``accel``. The upper
    cap ``v_max`` is applied afterwards as a clip (exact whenever a candidate does not hit both
    bounds, true of every sampled candidate).
    """
    k = accel.shape[0]
    free = np.empty((k, accel.shape[1] + 1))
    free[:, 0] = v0
    np.cumsum(accel * dt, axis=1, out=free[:, 1:])
    free[:, 1:] += v0
    floor = np.minimum.accumulate(np.minimum(free, 0.0), axis=1)
    return np.minimum(free - floor, v_max)


def rollout(
    x0: float,
    y0: float,
    psi0: float,
    v0: float,
    steer: np.ndarray,
    accel: np.ndarray,
    *,
    dt: float,
    params: BicycleParams = BicycleParams(),
) -> Rollout:
    """Integrate the bicycle forward (explicit Euler) for every candidate at once.

    Parameters
    ----------
    x0, y0 : float
        Start position [m].
    psi0 : float
        Start heading [rad].
    v0 : float
        Start speed [m/s], ≥ 0.
    steer : ndarray of shape (K, T)
        Steering angle over each step [rad] (clipped to ``±params.max_steer``).
    accel : ndarray of shape (K, T)
        Commanded acceleration over each step [m/s²].
    dt : float
        Step [s].

    Returns
    -------
    Rollout
    """
    steer = np.clip(np.asarray(steer, dtype=np.float64), -params.max_steer, params.max_steer)
    accel = np.asarray(accel, dtype=np.float64)
    v = saturated_speed(max(float(v0), 0.0), accel, dt, params.max_speed)
    k, t = steer.shape
    psi = np.empty((k, t + 1))
    psi[:, 0] = psi0
    np.cumsum(v[:, :-1] * np.tan(steer) * (dt / params.wheelbase), axis=1, out=psi[:, 1:])
    psi[:, 1:] += psi0
    step = v[:, :-1] * dt
    x = np.empty((k, t + 1))
    y = np.empty((k, t + 1))
    x[:, 0] = x0
    y[:, 0] = y0
    np.cumsum(step * np.cos(psi[:, :-1]), axis=1, out=x[:, 1:])
    np.cumsum(step * np.sin(psi[:, :-1]), axis=1, out=y[:, 1:])
    x[:, 1:] += x0
    y[:, 1:] += y0
    achieved = np.diff(v, axis=1) / dt
    return Rollout(x=x, y=y, psi=psi, v=v, steer=steer, accel=achieved, dt=dt)


def steering_for_path(
    y_path: np.ndarray,
    v: np.ndarray,
    psi0: float,
    *,
    dt: float,
    params: BicycleParams = BicycleParams(),
) -> np.ndarray:
    """Steering that makes the Euler-integrated bicycle follow a lateral path exactly.

    Inverts :func:`rollout` step by step: the heading over step ``k`` must satisfy
    ``v_k sin(psi_k) dt = y_{k+1} - y_k``, and ``psi_{k+1} - psi_k = v_k tan(delta_k) dt / L``.

    Parameters
    ----------
    y_path : ndarray of shape (K, T + 2)
        Wanted lateral positions [m] at ``0, dt, ..., (T+1)·dt`` (one extra instant fixes the
        heading at the end of the last step).
    v : ndarray of shape (K, T + 1)
        Speeds at ``0, ..., T·dt`` [m/s] (from the longitudinal plan).
    psi0 : float
        Current heading [rad].

    Returns
    -------
    ndarray of shape (K, T)
        Steering angles [rad]; not clipped, so a caller can tell infeasible paths apart.
    """
    dy = np.diff(y_path, axis=1)
    step = np.maximum(v, 0.05) * dt  # a near-stopped car cannot steer; avoid 0/0
    psi = np.arcsin(np.clip(dy / step, -0.99, 0.99))
    psi[:, 0] = psi0
    # while the car stands still its heading cannot change: hold the last heading it moved
    # with (a path that stops part-way then needs no steering at all at standstill)
    moving = v > 1e-9
    moving[:, 0] = True
    last = np.maximum.accumulate(np.where(moving, np.arange(v.shape[1]), 0), axis=1)
    psi = np.take_along_axis(psi, last, axis=1)
    dpsi = np.diff(psi, axis=1)
    return np.arctan(dpsi * params.wheelbase / step[:, :-1])
