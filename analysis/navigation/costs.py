"""Navigation cost terms (AutonoVi, Best et al. 2017) and the two proximity costs of paper §V.

Every term is an integral over the horizon (a sum over steps times ``dt``), vectorised over
candidates × neighbours × steps. Proximity distances use the *effective distance*

    d = sqrt(dx² + (κ·dy)²)

with ``dx``, ``dy`` the centre-to-centre offsets [m] and ``κ = lateral_scale``: a car one lane
over (3.7 m) is as far, for proximity, as a car κ·3.7 m ahead in the same lane. With plain
Euclidean distance a lane change would barely change any distance, and the cost could not tell
"beside, one lane over" from "right behind" (DESIGN §7 leaves d undefined; docs/navigation.md).

TDBM proximity (DESIGN §7, fixed form), per neighbour::

    c(d) = ρ · [ B_far · clip((d_t2 - d) / (d_t2 - d_t), 0, 1)
               + (B_r - B_far) · clip((d_t - d) / d_t, 0, 1) ]

which is B_r at d = 0, B_far at d = d_t, 0 from d_t2 on, linear in between and continuous; ρ is
the risk weight, B the attention weights. ``paper_literal=True`` evaluates the paper's equation
as printed: S_TDBM times the raw attentions (−2…2) and a middle piece ``(d_t2 - d)/d_t2``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.errors import InputError
from analysis.road import DEFAULT_BESIDE_BAND, PLACE_AHEAD, PLACE_BEHIND, PLACE_BESIDE, Road

__all__ = [
    "CostWeights",
    "ProximityParams",
    "attention_weight",
    "autonovi_proximity",
    "cost_field",
    "effective_distance",
    "proximity_integrals",
    "risk_weight",
    "smoothness_route_speed",
    "tdbm_proximity",
    "PLACE_AHEAD",
    "PLACE_BEHIND",
    "PLACE_BESIDE",
]


@dataclass(frozen=True)
class CostWeights:
    """Weights of the AutonoVi cost terms; the total is their weighted sum.

    Attributes
    ----------
    route : float
        [1/(m²·s)] × ``∫ (y - y_ref)² dt``, ``y_ref`` the centre of the route lane (the scene's
        ``road.route_lane``) or, without one, of the candidate's target lane: time spent between
        lanes or off the route.
    steer : float
        [1/(rad²·s)] × ``∫ delta² dt`` (sharp steering).
    steer_rate : float
        [s/rad²] × ``∫ delta'² dt``.
    accel : float
        [s³/m²] × ``∫ a² dt`` (hard braking and acceleration).
    jerk : float
        [s⁵/m²] × ``∫ j² dt``, the first step's jerk taken from the ego's current acceleration.
    lane_change : float
        Per lane changed (unnecessary lane changes) [1].
    speed : float
        [s/m²] × ``∫ (v - v_desired)² dt``.
    proximity : float
        Multiplies the TDBM proximity integral ``∫ Σ_n c(n) dt`` [1/s].
    f_vehicle : float
        AutonoVi's ``F_vehicle`` [1/s] multiplying ``∫ Σ_n exp(-d) dt``.
    """

    route: float = 0.01
    steer: float = 5.0
    steer_rate: float = 5.0
    accel: float = 0.05
    jerk: float = 0.002
    lane_change: float = 1.0
    speed: float = 0.02
    proximity: float = 12.0
    f_vehicle: float = 50.0


@dataclass(frozen=True)
class ProximityParams:
    """Geometry of the proximity costs and the transforms of fix (2).

    Attributes
    ----------
    d_t : float
        [m] effective distance up to which a neighbour is "near" (cost between B_r and B_far).
    d_t2 : float
        [m] effective distance beyond which a neighbour costs nothing.
    lateral_scale : float
        κ [1], weight of lateral offsets in the effective distance.
    beside_band : float
        [m] a neighbour in another lane within ±``beside_band`` longitudinally is *beside*
        (``adjacent`` attention); otherwise ahead/behind by the sign of ``dx``
        (:meth:`analysis.road.Road.relative_place`).
    risk_scale : float
        [1] scale σ of the risk weight ``ρ = 1 / (1 + exp(S_TDBM / σ))``.
    autonovi_scale : float
        [m] distance scale λ of AutonoVi's ``F exp(-d / λ)``; 1 m is the original form (the
        closed loop's tuning may lengthen it, so the baseline is not blind beyond 5 m).
    paper_literal : bool
        Evaluate the paper's printed formula instead (see module docstring).
    """

    d_t: float = 15.0
    d_t2: float = 35.0
    lateral_scale: float = 5.0
    beside_band: float = DEFAULT_BESIDE_BAND
    risk_scale: float = 1.0
    autonovi_scale: float = 1.0
    paper_literal: bool = False

    def __post_init__(self) -> None:
        if not 0.0 < self.d_t < self.d_t2:
            raise InputError(f"need 0 < d_t < d_t2; got d_t={self.d_t}, d_t2={self.d_t2}")
        if self.lateral_scale <= 0 or self.risk_scale <= 0 or self.autonovi_scale <= 0:
            raise InputError("`lateral_scale`, `risk_scale` and `autonovi_scale` must be > 0")


def risk_weight(s_tdbm: np.ndarray | float, scale: float = 1.0) -> np.ndarray:
    """Fix (2): positive risk ``1 / (1 + exp(S_TDBM / scale))`` in (0, 1), decreasing in S.

    ``S_TDBM`` is PC1 of the behaviour ratings, high = safe (DESIGN §6); 0 maps to 0.5.
    """
    z = np.clip(np.asarray(s_tdbm, dtype=np.float64) / scale, -60.0, 60.0)
    return 1.0 / (1.0 + np.exp(z))


def attention_weight(attention: np.ndarray | float) -> np.ndarray:
    """Fix (2): attention on −2…2 mapped to [0, 1] as ``(a + 2) / 4`` (clipped)."""
    return np.clip((np.asarray(attention, dtype=np.float64) + 2.0) / 4.0, 0.0, 1.0)


def effective_distance(dx: np.ndarray, dy: np.ndarray, lateral_scale: float) -> np.ndarray:
    """``sqrt(dx² + (κ dy)²)`` [m] (see module docstring)."""
    return np.sqrt(dx * dx + (lateral_scale * dy) ** 2)


def autonovi_proximity(d: np.ndarray, f_vehicle: float, scale: float = 1.0) -> np.ndarray:
    """AutonoVi's ``F_vehicle · exp(-d / scale)``, ``d`` and ``scale`` [m]."""
    return f_vehicle * np.exp(-np.asarray(d, dtype=np.float64) / scale)


def tdbm_proximity(
    d: np.ndarray,
    b_r: np.ndarray | float,
    b_far: np.ndarray | float,
    weight: np.ndarray | float,
    *,
    d_t: float,
    d_t2: float,
    paper_literal: bool = False,
) -> np.ndarray:
    """The TDBM piecewise proximity cost ``c(n)``, elementwise with broadcasting.

    Parameters
    ----------
    d : ndarray
        Distance [m], ≥ 0.
    b_r, b_far : ndarray
        Attention for the neighbour's place and for "far": weights in [0, 1] (fixed form) or
        the raw −2…2 values (``paper_literal``).
    weight : ndarray
        The risk weight ρ (fixed form) or ``S_TDBM`` itself (``paper_literal``).
    d_t, d_t2 : float
        Thresholds [m], ``0 < d_t < d_t2``.
    paper_literal : bool
        The paper's equation as printed (discontinuous at ``d_t``, sign follows S_TDBM).
    """
    d = np.asarray(d, dtype=np.float64)
    if paper_literal:
        inner = (d_t - d) * (b_r - b_far) / d_t + b_far
        middle = b_far * (d_t2 - d) / d_t2
        return np.where(d >= d_t2, 0.0, weight * np.where(d > d_t, middle, inner))
    far = np.clip((d_t2 - d) / (d_t2 - d_t), 0.0, 1.0)
    near = np.clip((d_t - d) / d_t, 0.0, 1.0)
    return weight * (b_far * far + (b_r - b_far) * near)


def proximity_integrals(
    ex: np.ndarray,
    ey: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    place_weights: np.ndarray | None,
    far_weight: np.ndarray | None,
    *,
    dt: float,
    road: Road,
    params: ProximityParams,
    f_vehicle: float | None = None,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The cost kernel: ``∫ Σ_n c(n) dt`` (TDBM) and ``∫ Σ_n F exp(-d) dt`` (AutonoVi).

    Parameters
    ----------
    ex, ey : ndarray of shape (K, T)
        Ego centre [m] at the steps being costed.
    nx, ny : ndarray of shape (N, T)
        Predicted neighbour centres [m] at the same steps.
    place_weights : ndarray of shape (N, 3) or None
        ``ρ · B_r`` for r = ahead (``following``), behind (``preceding``), beside
        (``adjacent``) in the fixed form, ``S · B_r`` with raw attentions in the paper-literal
        form; None skips the TDBM cost.
    far_weight : ndarray of shape (N,) or None
        ``ρ · B_far`` (``S · B_far`` when paper-literal).
    road : Road
        Its lane width decides the place rule (:meth:`analysis.road.Road.relative_place`).
    f_vehicle : float or None
        AutonoVi's factor; None skips the AutonoVi cost.

    Returns
    -------
    (tdbm, autonovi) : ndarray of shape (K,) or None each
    """
    if ex.size == 0 or nx.size == 0:
        zeros = np.zeros(ex.shape[0])
        return (None if place_weights is None else zeros), (None if f_vehicle is None else zeros)
    d, dx, dys = _effective_distances_f32(ex, ey, nx, ny, params.lateral_scale)
    autonovi = None
    if f_vehicle is not None:
        autonovi = _autonovi_integral(d, f_vehicle, dt, params.autonovi_scale)
    if place_weights is None or far_weight is None:
        return None, autonovi
    return dt * _tdbm_sum(d, dx, dys, place_weights, far_weight, road, params), autonovi


def _effective_distances_f32(
    ex: np.ndarray, ey: np.ndarray, nx: np.ndarray, ny: np.ndarray, kappa: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Effective distances ``d`` (K, N, T) with their ``dx`` and ``κ·dy``, in float32.

    float32 after moving the origin to the ego: centimetre precision within kilometres, half
    the memory traffic and twice the SIMD width of float64 for the K×N×T arrays."""
    x0, y0 = float(ex.flat[0]), float(ey.flat[0])
    f32 = np.float32
    exs, nxs = (ex - x0).astype(f32), (nx - x0).astype(f32)
    eys, nys = (kappa * (ey - y0)).astype(f32), (kappa * (ny - y0)).astype(f32)
    dx = nxs[None, :, :] - exs[:, None, :]
    dys = nys[None, :, :] - eys[:, None, :]  # κ·dy
    d = dx * dx
    d += dys * dys
    np.sqrt(d, out=d)
    return d, dx, dys


def _autonovi_integral(d: np.ndarray, f_vehicle: float, dt: float, scale: float) -> np.ndarray:
    """``∫ Σ_n F exp(-d / scale) dt`` per candidate, from the float32 distances (K, N, T)."""
    # float32 exp over the whole block: SIMD, ~1 ns per element; per-candidate sums of
    # n·t ≤ 6000 terms keep float32's relative error near 1e-6
    e = np.multiply(d, np.float32(-1.0 / scale))
    np.exp(e, out=e)
    out: np.ndarray = f_vehicle * dt * e.reshape(d.shape[0], -1).sum(axis=1).astype(np.float64)
    return out


def _tdbm_sum(
    d: np.ndarray,
    dx: np.ndarray,
    dys: np.ndarray,
    place_weights: np.ndarray,
    far_weight: np.ndarray,
    road: Road,
    params: ProximityParams,
) -> np.ndarray:
    """``Σ_t Σ_n c(n)`` per candidate (the TDBM integral before ``dt``).

    The far ramp runs on every element, the near ramp only where d < d_t: few elements in
    real scenes, so the place look-up runs on a small gathered subset."""
    f32 = np.float32
    k, n, t = d.shape
    m_far = np.subtract(f32(params.d_t2), d)
    m_far *= f32(1.0 / (params.d_t2 - params.d_t))
    np.clip(m_far, f32(0.0), f32(1.0), out=m_far)
    if params.paper_literal:
        # The printed middle piece has d_t2 as denominator; the near subset below then
        # replaces whatever this ramp gave there with the printed inner piece.
        m_far *= f32((params.d_t2 - params.d_t) / params.d_t2)
    total: np.ndarray = m_far.reshape(k, n, t).sum(axis=2, dtype=np.float64) @ np.asarray(
        far_weight, float
    )
    near = d <= params.d_t if params.paper_literal else d < params.d_t
    flat = np.flatnonzero(near)
    if not flat.size:
        return total
    kk, rest = np.divmod(flat, n * t)
    nn = rest // t
    dn = d.ravel()[flat].astype(np.float64)
    dxn = dx.ravel()[flat]
    # the place of the gathered near subset only, with dy recovered from κ·dy
    dyn = dys.ravel()[flat].astype(np.float64) / params.lateral_scale
    place = road.relative_place(dxn, dyn, beside_band=params.beside_band)
    b_r = place_weights[nn, place]
    far = far_weight[nn]
    if params.paper_literal:
        inner = (params.d_t - dn) * (b_r - far) / params.d_t + far
        contrib = inner - far * m_far.ravel()[flat]
    else:
        contrib = (b_r - far) * ((params.d_t - dn) / params.d_t)
    total += np.bincount(kk, weights=contrib, minlength=k)
    return total


def cost_field(
    px: np.ndarray,
    py: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    place_weights: np.ndarray,
    far_weight: np.ndarray,
    *,
    road: Road,
    params: ProximityParams = ProximityParams(),
) -> np.ndarray:
    """TDBM proximity ``Σ_n c(n)`` [1] with the ego centre at each point ``(px, py)``, now.

    The field the kernel :func:`proximity_integrals` integrates along a candidate: at the ego
    positions of a candidate, ``dt`` times the sum of this field over the steps is the kernel's
    TDBM cost of that candidate (tests/analysis/test_navigation_costs.py checks it). Written
    plainly in float64 from :func:`effective_distance`, :meth:`Road.relative_place` and
    :func:`tdbm_proximity`, it is also the reference the optimised kernel is tested against;
    the episode clip draws it as the cost map (paper Fig. 5).

    Parameters
    ----------
    px, py : ndarray of shape (G,)
        Road points [m] where the ego centre would be.
    nx, ny : ndarray of shape (N,)
        Neighbour centres [m].
    place_weights, far_weight : ndarray of shape (N, 3), (N,)
        As for :func:`proximity_integrals` (``ρ · B_r`` for ahead/behind/beside, ``ρ · B_far``;
        S-scaled raw attentions when ``params.paper_literal``).
    road : Road
    params : ProximityParams

    Returns
    -------
    ndarray of shape (G,)
    """
    px, py = np.asarray(px, dtype=np.float64), np.asarray(py, dtype=np.float64)
    nx, ny = np.asarray(nx, dtype=np.float64), np.asarray(ny, dtype=np.float64)
    if len(nx) == 0:
        return np.zeros(len(px))
    dx = nx[None, :] - px[:, None]
    dy = ny[None, :] - py[:, None]
    d = effective_distance(dx, dy, params.lateral_scale)
    place = road.relative_place(dx, dy, beside_band=params.beside_band)
    b_r = np.asarray(place_weights, dtype=np.float64)[np.arange(len(nx))[None, :], place]
    c = tdbm_proximity(
        d,
        b_r,
        np.asarray(far_weight, dtype=np.float64)[None, :],
        1.0,  # ρ (or S) is already in the weights
        d_t=params.d_t,
        d_t2=params.d_t2,
        paper_literal=params.paper_literal,
    )
    return c.sum(axis=1)


def smoothness_route_speed(
    y: np.ndarray,
    v: np.ndarray,
    steer: np.ndarray,
    accel: np.ndarray,
    *,
    y_ref: np.ndarray,
    v_desired: float,
    steer0: float,
    accel0: float,
    dt: float,
    weights: CostWeights,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Route, smoothness and speed terms per candidate.

    Parameters
    ----------
    y : ndarray of shape (K, T)
        Lateral positions [m] at the costed steps.
    v : ndarray of shape (K, T)
        Speeds [m/s] at the costed steps.
    steer, accel : ndarray of shape (K, T)
        Controls over each step [rad], [m/s²].
    y_ref : ndarray of shape (K,) or (K, 1)
        Reference lateral position [m] of each candidate.
    v_desired : float
        [m/s].
    steer0, accel0 : float
        The ego's current steering [rad] and acceleration [m/s²] (for the first rates).

    Returns
    -------
    (route, smoothness, speed) : ndarray of shape (K,) each
    """
    y_ref = np.asarray(y_ref, dtype=np.float64).reshape(-1, 1)
    route = weights.route * dt * ((y - y_ref) ** 2).sum(axis=1)
    steer_rate = np.diff(steer, axis=1, prepend=steer0) / dt
    jerk = np.diff(accel, axis=1, prepend=accel0) / dt
    smooth = dt * (
        weights.steer * (steer**2).sum(axis=1)
        + weights.steer_rate * (steer_rate**2).sum(axis=1)
        + weights.accel * (accel**2).sum(axis=1)
        + weights.jerk * (jerk**2).sum(axis=1)
    )
    speed = weights.speed * dt * ((v - v_desired) ** 2).sum(axis=1)
    return route, smooth, speed
