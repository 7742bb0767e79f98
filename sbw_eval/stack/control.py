"""Feedforward impedance control: the rendering law (5.5) and (6.1)/(6.2).

Both are written as per-sample functions over floats and arrays so the 1 kHz
kernels call them directly.  They use measured signals only: the quantized
angle ``θ_sen`` and the IIR-filtered velocity ``ω_IIR``.
"""

from __future__ import annotations

import numpy as np

from sbw_eval.stack.jit import njit
from sbw_eval.stack.steering_model import (
    damping_torque,
    damping_torque_sum,
    friction_torque,
    saturate,
    stiffness_torque,
    stiffness_torque_sum,
)


@njit
def rendering_torque(
    omega_iir: float, theta_sen: float, b_m: float, f_m: float, k_f: float, k_m: float
) -> float:
    """Motor torque of the linear rendering model (5.5) [N·m].

    ``T_mot = B_m ω_IIR + F_m sat(k_f ω_IIR) + K_m θ_sen``.

    Parameters
    ----------
    omega_iir
        Filtered velocity [rad/s].
    theta_sen
        Quantized angle [rad].
    b_m, f_m, k_f, k_m
        ``B_m`` [N·m·s/rad], ``F_m`` [N·m], ``k_f`` [s/rad], ``K_m`` [N·m/rad].
    """
    return b_m * omega_iir + f_m * saturate(k_f * omega_iir) + k_m * theta_sen  # (5.5)


@njit
def feedforward_torque(
    theta_sen: float,
    omega_iir: float,
    theta0: float,
    a: np.ndarray,
    b: np.ndarray,
    f_sen_per_dps: float,
    rho_d: float,
    rho_f: float,
    rho_k: float,
) -> float:
    """Feedforward impedance control with parameter update (6.2) [N·m].

    ``T_f = ρ_d T_f.d(ω_IIR) + ρ_f T_f.f(ω_IIR) + ρ_k T_f.s(θ_sen)``; with all
    ``ρ = 1`` this is (6.1).

    Parameters
    ----------
    theta_sen, omega_iir
        Quantized angle [rad] and filtered velocity [rad/s].
    theta0
        Elastic equilibrium after the speed fade (3.10) [rad].
    a, b
        Coefficients at the current speed (3.6).
    f_sen_per_dps
        Friction sensitivity [1/(deg/s)].
    rho_d, rho_f, rho_k
        Update ratios (6.3) [-].
    """
    return (
        rho_d * damping_torque(omega_iir, b)  # (6.2) damping
        + rho_f * friction_torque(omega_iir, b, f_sen_per_dps)  # (6.2) friction
        + rho_k * stiffness_torque(theta_sen, theta0, a)  # (6.2) stiffness
    )


@njit
def feedforward_torque_sum(
    theta_sen: float, omega_iir: float, theta0: float, a: np.ndarray, b: np.ndarray,
    f_sen_per_dps: float, rho_d: float, rho_f: float, rho_k: float, a_sum: float, b_sum: float,
) -> float:  # fmt: skip
    """:func:`feedforward_torque` (6.2) with the basis-coefficient sums given [N·m].

    ``a_sum`` and ``b_sum`` are :func:`sbw_eval.stack.steering_model.coefficient_sum`
    of ``a`` (19 terms) and ``b`` (30 terms), computed when the speed changes; the
    result is bit for bit :func:`feedforward_torque`.
    """
    return (
        rho_d * damping_torque_sum(omega_iir, b, b_sum)  # (6.2) damping
        + rho_f * friction_torque(omega_iir, b, f_sen_per_dps)  # (6.2) friction
        + rho_k * stiffness_torque_sum(theta_sen, theta0, a, a_sum)  # (6.2) stiffness
    )
