r"""Steering-wheel (hand-wheel) plant, equation (2.2).

.. math:: J_s \\ddot\\theta + B_s \\dot\\theta + F_s \\operatorname{sgn}(\\dot\\theta)
          + T_{mot} = T_{sw}

The continuous plant is integrated on ``substeps`` sub-steps per controller
sample with the motor torque held (zero-order hold).  Coulomb friction uses a
stick-slip treatment: a wheel at rest stays at rest while the magnitude of the
net applied torque does not exceed ``F_s``; a moving wheel whose velocity would
change sign inside a sub-step is stopped at zero and the stick test decides the
next sub-step.  A bare ``sign()`` would chatter and fake limit cycles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbw_eval.stack.jit import njit
from sbw_eval.validation import non_negative, positive, positive_int


@dataclass(frozen=True, kw_only=True)
class HandWheelParams:
    """Hand-wheel plant parameters (Table 2 defaults).

    Attributes
    ----------
    inertia_kgm2
        Inertia ``J_s`` [kg·m²].
    damping_nms_per_rad
        Viscous damping ``B_s`` [N·m·s/rad].
    friction_nm
        Coulomb friction ``F_s`` [N·m].
    substeps
        Integration sub-steps per controller sample [-], 1 … 1000.
    """

    inertia_kgm2: float = 0.0019
    damping_nms_per_rad: float = 0.011
    friction_nm: float = 0.25
    substeps: int = 20

    def __post_init__(self) -> None:
        positive("inertia_kgm2", self.inertia_kgm2)
        non_negative("damping_nms_per_rad", self.damping_nms_per_rad)
        non_negative("friction_nm", self.friction_nm)
        positive_int("substeps", self.substeps, 1, 1000)

    def as_array(self) -> np.ndarray:
        """Return ``[J_s, B_s, F_s]`` for the compiled kernels."""
        return np.array([self.inertia_kgm2, self.damping_nms_per_rad, self.friction_nm])


@njit
def plant_substep(
    theta: float,
    omega: float,
    applied_torque: float,
    inertia: float,
    damping: float,
    friction: float,
    h: float,
) -> tuple[float, float]:
    """Advance the hand wheel by one sub-step of length ``h``.

    Parameters
    ----------
    theta, omega
        Angle [rad] and angular velocity [rad/s] at the start of the sub-step.
    applied_torque
        ``T_sw - T_mot`` [N·m], everything but the plant's own load.
    inertia, damping, friction
        ``J_s`` [kg·m²], ``B_s`` [N·m·s/rad], ``F_s`` [N·m].
    h
        Sub-step length [s].

    Returns
    -------
    tuple of float
        Angle [rad] and angular velocity [rad/s] at the end of the sub-step.

    Notes
    -----
    Viscous damping is implicit (unconditionally stable); friction is
    handled by the stick test, so a wheel at rest with
    ``|applied_torque| <= F_s`` stays exactly at rest.  Angle uses the
    trapezoidal rule.
    """
    gain = h / inertia
    return plant_substep_pre(
        theta, omega, applied_torque, friction, h, gain, 1.0 / (1.0 + gain * damping)
    )


@njit
def plant_substep_pre(
    theta: float,
    omega: float,
    applied_torque: float,
    friction: float,
    h: float,
    gain: float,
    inv_implicit: float,
) -> tuple[float, float]:
    """:func:`plant_substep` with the step constants precomputed (the hot loop).

    Parameters
    ----------
    theta, omega, applied_torque, friction, h
        As :func:`plant_substep`.
    gain
        ``h / J`` [s/(kg·m²)].
    inv_implicit
        ``1 / (1 + h B / J)`` [-], the implicit viscous damping factor.
    """
    if omega == 0.0:
        if abs(applied_torque) <= friction:  # sticking (2.2) with |T| <= F_s
            return theta, 0.0
        drive = applied_torque - friction if applied_torque > 0.0 else applied_torque + friction
        omega_new = gain * drive * inv_implicit
    else:
        fric = friction if omega > 0.0 else -friction  # F_s sgn(θ̇)
        omega_new = (omega + gain * (applied_torque - fric)) * inv_implicit
        if omega_new * omega < 0.0:  # velocity reversal inside the step: stop, re-test stick
            omega_new = 0.0
    theta_new = theta + 0.5 * h * (omega + omega_new)
    return theta_new, omega_new
