"""Feel commands beside the feedforward model.

The virtual spring (6.7, 6.8) and the two baselines of 7.3 (Fig. 7.15):

* Virtual spring with dead zone (6.8): ``k_virtual`` times the excess of
  ``θ_sen − θ_r,sen`` (hand-wheel angle minus sensed rack steer) beyond
  ``±θ_z``.  Rack steer is already in hand-wheel coordinates, so ``G_r x_r``
  of (6.7) is ``θ_r,sen``.  It carries curb strikes and gravel to the hands;
  the dead zone hides normal tracking error and sensor quantization.
* Rack-force baseline (after Fankem & Müller): the stiffness part of the feel
  is the estimated rack load (rack motor torque minus the rack's own inertia,
  damping and friction), scaled by ``gain`` and low-passed; damping and
  friction come from the model as in (6.2).
* Position-error baseline: the stiffness part is ``gain · (θ_sen − θ_r,sen)``
  (position-position bilateral control); damping and friction from the model.

Both baselines are tuned to the proposed controller's low-frequency feel by
their ``gain`` (see :func:`sbw_eval.stack.simulate.tune_baseline`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbw_eval.stack.jit import njit
from sbw_eval.stack.sensors import DEG
from sbw_eval.validation import in_range, non_negative


@dataclass(frozen=True, kw_only=True)
class VirtualSpringParams:
    """Virtual spring with dead zone (6.8).

    Attributes
    ----------
    stiffness_nm_per_rad
        ``k_virtual`` [N·m/rad], ≥ 0 (0 switches the spring off).
    dead_zone_rad
        ``θ_z`` [rad], ≥ 0.
    """

    stiffness_nm_per_rad: float = 10.0
    dead_zone_rad: float = 0.5 * DEG

    def __post_init__(self) -> None:
        non_negative("stiffness_nm_per_rad", self.stiffness_nm_per_rad)
        in_range("dead_zone_rad", self.dead_zone_rad, 0.0, 0.5)


@njit
def virtual_spring_torque(
    theta_sen: float, rack_sen: float, k_virtual: float, dead_zone: float
) -> float:
    """Dead-zone virtual spring (6.8) [N·m]."""
    err = theta_sen - rack_sen  # (6.7) θ_sen[h] − G_r x_r[h]
    if err >= dead_zone:
        return k_virtual * (err - dead_zone)  # (6.8)
    if err <= -dead_zone:
        return k_virtual * (err + dead_zone)  # (6.8)
    return 0.0  # (6.8) dead zone


@njit
def rack_load_estimate(
    rack_motor_torque: float, accel: float, omega: float,
    inertia: float, damping: float, friction: float, eps: float,
) -> float:  # fmt: skip
    """Rack load from the rack motor torque minus the rack's own dynamics [N·m].

    ``T_m,r − M_r θ̈̂_r − b_r θ̇̂_r − F_r sat(θ̇̂_r/ε)`` with the nominal rack
    parameters: the measured "rack force" of a rack-force feel.
    """
    return (
        rack_motor_torque
        - inertia * accel
        - damping * omega
        - friction * min(1.0, max(-1.0, omega / eps))
    )


@dataclass(frozen=True, kw_only=True)
class BaselineParams:
    """Gains of the baseline feel controllers.

    Attributes
    ----------
    rack_force_gain
        Hand-wheel torque per rack load [-] of the rack-force baseline.
    rack_force_cutoff_hz
        First-order low-pass on the rack load [Hz], > 0.
    position_gain_nm_per_rad
        Stiffness on the tracking error of the position-error baseline [N·m/rad].
    """

    rack_force_gain: float = 0.2
    rack_force_cutoff_hz: float = 20.0
    position_gain_nm_per_rad: float = 30.0

    def __post_init__(self) -> None:
        non_negative("rack_force_gain", self.rack_force_gain)
        in_range("rack_force_cutoff_hz", self.rack_force_cutoff_hz, 0.0, 500.0, low_open=True)
        non_negative("position_gain_nm_per_rad", self.position_gain_nm_per_rad)

    def lowpass_coefficient(self, sample_time_s: float) -> float:
        """Discrete first-order low-pass pole ``exp(−2π f_c T)`` [-]."""
        return float(np.exp(-2.0 * np.pi * self.rack_force_cutoff_hz * sample_time_s))
