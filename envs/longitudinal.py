"""Longitudinal control of the SBW ego in traffic: an IDM cruise controller.

The driver agents of this project only steer.  In traffic the ego's speed is
set by an adaptive cruise controller, the Intelligent Driver Model (IDM) of
Treiber, Hennecke and Helbing (2000), following the leader in its lane and
otherwise holding the set speed.  The environments evaluate it at each
traffic tick and integrate the speed per 1 ms sample.

References
----------
M. Treiber, A. Hennecke, D. Helbing, "Congested traffic states in empirical
observations and microscopic simulations", Phys. Rev. E 62 (2000) 1805.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sbw_eval.validation import in_range, positive


@dataclass(frozen=True, kw_only=True)
class CruiseParams:
    """IDM parameters of the ego's cruise controller.

    Attributes
    ----------
    max_accel_mps2
        Maximum acceleration ``a`` [m/s²], (0, 5].
    comfort_decel_mps2
        Comfortable deceleration ``b`` [m/s²], (0, 9].
    max_decel_mps2
        Hard limit of the commanded deceleration [m/s²], (0, 10].
    time_gap_s
        Desired time gap ``T`` [s], (0, 5].
    min_gap_m
        Jam distance ``s_0`` [m], [0, 20].
    delta
        Acceleration exponent, [1, 8].
    """

    max_accel_mps2: float = 1.5
    comfort_decel_mps2: float = 3.0
    max_decel_mps2: float = 8.0
    time_gap_s: float = 1.5
    min_gap_m: float = 5.0
    delta: float = 4.0

    def __post_init__(self) -> None:
        in_range("max_accel_mps2", self.max_accel_mps2, 0.0, 5.0, low_open=True)
        in_range("comfort_decel_mps2", self.comfort_decel_mps2, 0.0, 9.0, low_open=True)
        in_range("max_decel_mps2", self.max_decel_mps2, 0.0, 10.0, low_open=True)
        in_range("time_gap_s", self.time_gap_s, 0.0, 5.0, low_open=True)
        in_range("min_gap_m", self.min_gap_m, 0.0, 20.0)
        in_range("delta", self.delta, 1.0, 8.0)


def idm_acceleration(
    speed_mps: float,
    set_speed_mps: float,
    gap_m: float | None = None,
    leader_speed_mps: float | None = None,
    params: CruiseParams | None = None,
) -> float:
    """IDM acceleration [m/s²], limited to ``[-max_decel, max_accel]``.

    Parameters
    ----------
    speed_mps
        Ego speed [m/s].
    set_speed_mps
        Desired (set) speed [m/s], > 0.
    gap_m
        Bumper-to-bumper gap to the leader [m]; ``None`` for a free road.
    leader_speed_mps
        Leader speed [m/s] (ignored without a leader).
    params
        Controller parameters.

    Notes
    -----
    ``a_IDM = a [1 − (v/v_0)^δ − (s*/s)²]`` with
    ``s* = s_0 + v T + v Δv / (2 √(a b))`` and ``Δv = v − v_lead``.
    """
    p = params if params is not None else CruiseParams()
    if type(set_speed_mps) is float and 0.0 < set_speed_mps < math.inf:
        v0 = set_speed_mps  # the environments' own case, checked without conversions
    else:
        v0 = positive("set_speed_mps", set_speed_mps)
    free = 1.0 - (max(speed_mps, 0.0) / v0) ** p.delta
    interaction = 0.0
    if gap_m is not None and leader_speed_mps is not None:
        dv = speed_mps - leader_speed_mps
        s_star = p.min_gap_m + max(
            0.0,
            speed_mps * p.time_gap_s
            + speed_mps * dv / (2.0 * math.sqrt(p.max_accel_mps2 * p.comfort_decel_mps2)),
        )
        interaction = (s_star / max(gap_m, 0.1)) ** 2
    acc = p.max_accel_mps2 * (free - interaction)
    if acc != acc:  # NaN passes, as through numpy.clip
        return float(acc)
    return float(min(max(acc, -p.max_decel_mps2), p.max_accel_mps2))


def speed_profile(speed_mps: float, accel_mps2: float, offsets_s: np.ndarray) -> np.ndarray:
    """Speed at each sample of a decision under a constant acceleration, never below 0 [m/s]."""
    return np.maximum(speed_mps + accel_mps2 * offsets_s, 0.0)


CURVE_LAT_ACC_MPS2 = 3.0
"""Lateral acceleration the cruise control allows in curves [m/s²] (speed ``√(a/|κ|)``)."""

CURVE_MU_SHARE = 0.6
"""Share of the friction ``μ g`` the speed plan uses in curves where it knows μ ahead (SUMO) [-]."""

GRAVITY_MPS2 = 9.81
"""Gravitational acceleration [m/s²]."""

CURVE_SETTLE_S = 2.0
"""How long before a curve the SUMO ego is at the curve's speed [s] (the driver's preview)."""

CURVE_BRAKE_TIME_S = 0.3
"""Time constant of braking to the speed a curve ahead allows [s]."""

MIN_CURVE_SPEED_MPS = 0.5
"""Lowest speed a curve limit asks for [m/s] (the car never stops for a curve)."""


def curve_speed_mps(
    set_speed_mps: float,
    ahead_m: np.ndarray,
    curvature_1pm: np.ndarray,
    comfort_decel_mps2: float,
    lat_acc_mps2: float | np.ndarray = CURVE_LAT_ACC_MPS2,
    settle_s: float = 0.0,
) -> float:
    """Set speed limited by the curves ahead [m/s] (the speed plan of every traffic env).

    A curve ``d`` ahead with curvature ``κ`` allows ``√(v_c² + 2 b d)``,
    ``v_c² = a_lat / |κ|``, ``b`` the comfortable deceleration: the car
    slows before the curve rather than in it.  Samples with ``|κ| ≤ 10⁻⁶``
    do not limit; the result is at least :data:`MIN_CURVE_SPEED_MPS`.

    Parameters
    ----------
    set_speed_mps
        Speed without curves [m/s].
    ahead_m, curvature_1pm
        Distance ahead of the car ``d ≥ 0`` [m] and path curvature there [1/m].
    comfort_decel_mps2
        ``b`` [m/s²].
    lat_acc_mps2
        ``a_lat`` [m/s²], one value or one per sample.
    settle_s
        Reach each curve's speed this long before the curve (its distance
        shortened by ``settle_s · v_c``): a driver who previews the curve
        turns in at the speed it allows, not while still braking [s].
    """
    limit = set_speed_mps
    kappa = np.abs(np.asarray(curvature_1pm, dtype=float))
    tight = kappa > 1e-6
    if tight.any():
        d = np.asarray(ahead_m, dtype=float)[tight]
        lat = lat_acc_mps2 if np.ndim(lat_acc_mps2) == 0 else np.asarray(lat_acc_mps2)[tight]
        v_c2 = lat / kappa[tight]
        if settle_s > 0.0:
            d = np.maximum(d - settle_s * np.sqrt(v_c2), 0.0)
        lowest = float(np.sqrt(np.min(v_c2 + 2.0 * comfort_decel_mps2 * d)))
        limit = min(limit, lowest)
    return max(limit, MIN_CURVE_SPEED_MPS)


def curve_lat_acc_mps2(mu: float | np.ndarray) -> float | np.ndarray:
    """Lateral acceleration the speed plan allows on friction ``μ`` [m/s²].

    ``min(CURVE_LAT_ACC_MPS2, CURVE_MU_SHARE · μ · g)``: the comfort limit on
    grippy roads (μ ≥ 0.51), a share of the grip on slippery ones.
    """
    return np.minimum(CURVE_LAT_ACC_MPS2, CURVE_MU_SHARE * GRAVITY_MPS2 * np.asarray(mu))


def curve_brake_mps2(
    accel_mps2: float, speed_mps: float, limit_mps: float, params: CruiseParams
) -> float:
    """Acceleration that also follows the curve limit ``limit_mps`` [m/s²].

    IDM's free-road term brakes only gently above its set speed (a tenth
    over it: −0.46 a); the curve limit of :func:`curve_speed_mps` is a plan
    (the speed from which comfortable braking reaches the curve's speed), so
    it is tracked with :data:`CURVE_BRAKE_TIME_S`, never harder than
    ``max_decel``.
    """
    track = (limit_mps - speed_mps) / CURVE_BRAKE_TIME_S
    return float(max(min(accel_mps2, track), -params.max_decel_mps2))
