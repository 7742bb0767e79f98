"""The built-in feel controllers through the :class:`FeelController` interface.

* ``proposed`` — feedforward impedance control with the passivity-based
  parameter update plus the dead-zone virtual spring, (6.2), (6.8), (6.9):
  ``T = ρ_d T_f.d + ρ_f T_f.f + ρ_k T_f.s + T_add,d``.
* ``proposed-no-update`` — the same law at the fixed design (ρ = 1 on the
  nominal sensor).
* ``rack-force`` — model damping and friction plus a low-passed, scaled
  estimate of the rack load (after Fankem & Müller, 7.3):
  ``y ← a y + (1 − a) g (T_m,r − M_r θ̈̂_r − b_r θ̇̂_r − F_r sat(θ̇̂_r/ε))``.
* ``torque-feedback-smc`` and ``admittance`` — chapter 1's controllers
  (:mod:`sbw_eval.stack.controllers.chapter1`).
* ``position-error`` — model damping and friction plus ``K_pe (θ_sen − θ_r,sen)``
  (position-position bilateral control, 7.3); the rack control does not adapt
  ``k̂_r`` (``adapts_rack_stiffness = False``), or it would learn the load away and
  the tracking error that carries the feel would vanish.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sbw_eval.stack.control import feedforward_torque_sum
from sbw_eval.stack.controllers.chapter1 import (
    ADMITTANCE,
    TORQUE_FEEDBACK_SMC,
    admittance_step,
    torque_feedback_smc_step,
)
from sbw_eval.stack.controllers.interface import (
    SIG_A_SUM,
    SIG_B_SUM,
    SIG_F_SEN,
    SIG_OMEGA_IIR,
    SIG_RACK_ACCEL,
    SIG_RACK_MOTOR_PREV,
    SIG_RACK_OMEGA,
    SIG_RACK_SEN,
    SIG_THETA0,
    SIG_THETA_SEN,
    FeelController,
)
from sbw_eval.stack.feel import rack_load_estimate, virtual_spring_torque
from sbw_eval.stack.jit import njit_step
from sbw_eval.stack.steering_model import damping_torque_sum, friction_torque

# parameter vectors ------------------------------------------------------------------------
P_VS_K, P_VS_Z = 0, 1
"""``proposed``: virtual-spring stiffness [N·m/rad] and dead zone [rad] (6.8)."""
P_RF_GAIN, P_RF_POLE, P_RF_INERTIA, P_RF_DAMPING, P_RF_FRICTION, P_RF_EPS = range(6)
"""``rack-force``: gain [-], low-pass pole [-], nominal rack ``M_r, b_r, F_r`` and the
friction velocity ``ε`` of the rack control [rad/s]."""
P_PE_GAIN = 0
"""``position-error``: stiffness on the tracking error [N·m/rad]."""
X_RF_LOAD = 0
"""``rack-force`` state: the low-passed scaled rack load [N·m]."""


@njit_step
def proposed_step(
    sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray, x: np.ndarray
) -> tuple[float, float, float]:
    """(6.9): the updated feedforward (6.2) plus the virtual spring (6.8) [N·m]."""
    t_f = feedforward_torque_sum(
        sig[SIG_THETA_SEN], sig[SIG_OMEGA_IIR], sig[SIG_THETA0], a, b, sig[SIG_F_SEN],
        rho[0], rho[1], rho[2], sig[SIG_A_SUM], sig[SIG_B_SUM],
    )  # fmt: skip
    t_add = virtual_spring_torque(sig[SIG_THETA_SEN], sig[SIG_RACK_SEN], p[P_VS_K], p[P_VS_Z])
    return t_f + t_add, t_f, t_add  # (6.9)


@njit_step
def model_damping_friction(sig: np.ndarray, b: np.ndarray) -> float:
    """Damping and friction of the steering model (3.4) at the filtered rate [N·m]."""
    w = sig[SIG_OMEGA_IIR]
    return damping_torque_sum(w, b, sig[SIG_B_SUM]) + friction_torque(w, b, sig[SIG_F_SEN])


@njit_step
def rack_force_step(
    sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray, x: np.ndarray
) -> tuple[float, float, float]:
    """Model damping and friction plus the low-passed scaled rack load [N·m]."""
    damp_fric = model_damping_friction(sig, b)
    load = rack_load_estimate(
        sig[SIG_RACK_MOTOR_PREV], sig[SIG_RACK_ACCEL], sig[SIG_RACK_OMEGA],
        p[P_RF_INERTIA], p[P_RF_DAMPING], p[P_RF_FRICTION], p[P_RF_EPS],
    )  # fmt: skip
    pole = p[P_RF_POLE]
    x[X_RF_LOAD] = pole * x[X_RF_LOAD] + (1.0 - pole) * p[P_RF_GAIN] * load
    return damp_fric + x[X_RF_LOAD], damp_fric + x[X_RF_LOAD], 0.0


@njit_step
def position_error_step(
    sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray, x: np.ndarray
) -> tuple[float, float, float]:
    """Model damping and friction plus ``K_pe (θ_sen − θ_r,sen)`` [N·m]."""
    damp_fric = model_damping_friction(sig, b)
    t_pe = p[P_PE_GAIN] * (sig[SIG_THETA_SEN] - sig[SIG_RACK_SEN])
    return damp_fric + t_pe, damp_fric + t_pe, 0.0


def _spring(_params: Any, config: Any) -> np.ndarray:
    return np.array([config.spring.stiffness_nm_per_rad, config.spring.dead_zone_rad])


def _rack_force(_params: Any, config: Any) -> np.ndarray:
    bl, r = config.baselines, config.rack
    return np.array(
        [
            bl.rack_force_gain,
            bl.lowpass_coefficient(config.sensor.sample_time_s),
            *r.as_array(),
            config.smc.friction_velocity_rad_s,
        ]
    )


def _position_error(_params: Any, config: Any) -> np.ndarray:
    return np.array([config.baselines.position_gain_nm_per_rad])


PROPOSED = FeelController(
    name="proposed",
    step=proposed_step,
    parameters=_spring,
    uses_update=True,
    renders_steering_model=True,
    description="(6.9): feedforward impedance with passivity-based update + virtual spring",
)
PROPOSED_NO_UPDATE = FeelController(
    name="proposed-no-update",
    step=proposed_step,
    parameters=_spring,
    renders_steering_model=True,
    description="(6.9) at the fixed design (ρ = 1)",
)
RACK_FORCE = FeelController(
    name="rack-force",
    step=rack_force_step,
    parameters=_rack_force,
    state_size=1,
    description="model damping/friction + low-passed rack-load estimate (7.3)",
)
POSITION_ERROR = FeelController(
    name="position-error",
    step=position_error_step,
    parameters=_position_error,
    adapts_rack_stiffness=False,
    description="model damping/friction + gain on the tracking error (7.3)",
)
BUILT_INS: dict[str, FeelController] = {
    c.name: c
    for c in (
        PROPOSED, PROPOSED_NO_UPDATE, RACK_FORCE, POSITION_ERROR, TORQUE_FEEDBACK_SMC, ADMITTANCE
    )
}  # fmt: skip
"""The built-in controllers by name."""
MODE: dict[str, int] = {name: i for i, name in enumerate(BUILT_INS)}
"""The kernel's ``C_MODE`` of each built-in (written by
:meth:`sbw_eval.stack.config.SbwConfig.config_row`, read by :func:`builtin_step`)."""
MODE_PROPOSED = MODE[PROPOSED.name]
MODE_PROPOSED_NO_UPDATE = MODE[PROPOSED_NO_UPDATE.name]
MODE_RACK_FORCE = MODE[RACK_FORCE.name]
MODE_POSITION_ERROR = MODE[POSITION_ERROR.name]
MODE_TORQUE_FEEDBACK_SMC = MODE[TORQUE_FEEDBACK_SMC.name]
MODE_ADMITTANCE = MODE[ADMITTANCE.name]


@njit_step
def builtin_step(
    mode: int, sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray,
    x: np.ndarray,
) -> tuple[float, float, float]:  # fmt: skip
    """The built-in controller of mode ``mode`` (:data:`MODE`), one sample."""
    if mode == MODE_PROPOSED or mode == MODE_PROPOSED_NO_UPDATE:
        return proposed_step(sig, a, b, rho, p, x)
    if mode == MODE_RACK_FORCE:
        return rack_force_step(sig, a, b, rho, p, x)
    if mode == MODE_POSITION_ERROR:
        return position_error_step(sig, a, b, rho, p, x)
    if mode == MODE_TORQUE_FEEDBACK_SMC:
        return torque_feedback_smc_step(sig, a, b, rho, p, x)
    return admittance_step(sig, a, b, rho, p, x)
