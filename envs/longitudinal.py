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
