"""Hand-wheel actuators of chapter 2: direct drive, geared motor, MR damper.

The feel controller commands a torque; the actuator decides what reaches the
wheel (the faults' saturation and slew act on the command first,
:mod:`sbw_eval.stack.faults`):

* ``direct`` — the direct-drive PMSM the dissertation adopts (2.2): the
  command is delivered as it is (torque ripple neglected, chapter 2).
* ``geared`` — a motor behind a gear of ratio ``N`` (Fig. 2.3): the motor's
  torque ripple ``A_r sin(k N θ)`` (order ``k`` per motor revolution, the
  motor turning ``N θ``) is amplified by the gear, ``T = T_cmd + N A_r
  sin(k N θ)``; the gear has backlash ``b``: after a torque reversal the
  motor side (reflected inertia ``J_r``) crosses the gap, ``ġ = v``,
  ``J_r v̇ = T``, delivering nothing until it meets the other flank.
* ``mr-damper`` — a magnetorheological damper, Bouc–Wen model (2.1) after
  Spencer et al. (1997) in rotary form, driven by a commanded current ``i``:
  ``T = c(i) θ̇ + α(i) z``, ``ż = δ θ̇ − β θ̇ |z|^n − γ |θ̇| z |z|^(n−1)``,
  ``c = c_0 + c_1 i``, ``α = α_0 + α_1 i``.  Semi-active: it can only
  dissipate, so the current is ``i = i_max min(1, |T_cmd| / (α_1 i_max))``
  when the command opposes the motion (``T_cmd θ̇ > 0``) and 0 otherwise;
  a command to push the wheel at rest (to centre it) cannot be delivered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbw_eval.errors import ParameterError
from sbw_eval.stack.jit import njit_step
from sbw_eval.validation import in_range, non_negative

ACTUATORS = ("direct", "geared", "mr-damper")
"""Actuator kinds (the kernel's ``C_ACT_KIND`` is the index)."""
ACT_DIRECT, ACT_GEARED, ACT_MR = range(3)
N_ACT_PARAMS = 10
"""Parameter columns reserved for an actuator."""
N_ACT_STATE = 4
"""State entries reserved for an actuator."""
X_GAP, X_GAP_RATE, X_Z = 0, 1, 2
"""Actuator state: backlash gap position [rad] and rate [rad/s]; Bouc–Wen ``z`` [-]."""


@dataclass(frozen=True, kw_only=True)
class GearedMotorParams:
    """Geared motor (Fig. 2.3).

    Attributes
    ----------
    ratio
        Gear ratio ``N`` [-], ≥ 1.
    ripple_order
        Ripple periods per motor revolution ``k`` [-], ≥ 0 (a 6-pulse PMSM: 6).
    ripple_amplitude_nm
        Ripple amplitude at the motor ``A_r`` [N·m], ≥ 0.
    backlash_rad
        Total gap ``b`` at the wheel [rad], ≥ 0.
    reflected_inertia_kgm2
        Motor-side inertia seen at the wheel ``J_r = N² J_m`` [kg·m²], > 0.
    """

    ratio: float = 15.0
    ripple_order: float = 6.0
    ripple_amplitude_nm: float = 0.01
    backlash_rad: float = np.deg2rad(0.3)
    reflected_inertia_kgm2: float = 0.01

    def __post_init__(self) -> None:
        in_range("ratio", self.ratio, 1.0, 200.0)
        non_negative("ripple_order", self.ripple_order)
        non_negative("ripple_amplitude_nm", self.ripple_amplitude_nm)
        in_range("backlash_rad", self.backlash_rad, 0.0, 0.2)
        in_range("reflected_inertia_kgm2", self.reflected_inertia_kgm2, 0.0, 10.0, low_open=True)

    def as_array(self) -> np.ndarray:
        """``[N, k, A_r, b, J_r]`` for the kernel."""
        return np.array(
            [self.ratio, self.ripple_order, self.ripple_amplitude_nm, self.backlash_rad,
             self.reflected_inertia_kgm2]
        )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class MrDamperParams:
    """Rotary MR damper, Bouc–Wen (2.1), at the hand wheel.

    Attributes
    ----------
    viscous_nms_per_rad, viscous_per_a
        ``c_0`` [N·m·s/rad] and ``c_1`` [N·m·s/(rad·A)].
    hysteretic_nm, hysteretic_nm_per_a
        ``α_0`` [N·m] and ``α_1`` [N·m/A].
    delta_per_rad, beta_per_rad, gamma_per_rad
        ``δ``, ``β``, ``γ`` of (2.1) [1/rad].
    exponent
        ``n`` [-], ≥ 1.
    current_max_a
        Largest current ``i_max`` [A], > 0.
    """

    viscous_nms_per_rad: float = 0.02
    viscous_per_a: float = 0.1
    hysteretic_nm: float = 0.05
    hysteretic_nm_per_a: float = 1.5
    delta_per_rad: float = 300.0
    beta_per_rad: float = 150.0
    gamma_per_rad: float = 150.0
    exponent: float = 2.0
    current_max_a: float = 2.0

    def __post_init__(self) -> None:
        for name in ("viscous_nms_per_rad", "viscous_per_a", "hysteretic_nm",
                     "hysteretic_nm_per_a", "beta_per_rad", "gamma_per_rad"):  # fmt: skip
            non_negative(name, getattr(self, name))
        in_range("delta_per_rad", self.delta_per_rad, 0.0, 1e5, low_open=True)
        in_range("exponent", self.exponent, 1.0, 10.0)
        in_range("current_max_a", self.current_max_a, 0.0, 100.0, low_open=True)
        if self.hysteretic_nm_per_a <= 0.0:
            raise ParameterError("hysteretic_nm_per_a", "must be > 0 (the current's authority)")

    def as_array(self) -> np.ndarray:
        """``[c_0, c_1, α_0, α_1, δ, β, γ, n, i_max]`` for the kernel."""
        return np.array(
            [self.viscous_nms_per_rad, self.viscous_per_a, self.hysteretic_nm,
             self.hysteretic_nm_per_a, self.delta_per_rad, self.beta_per_rad,
             self.gamma_per_rad, self.exponent, self.current_max_a]
        )  # fmt: skip


@njit_step
def geared_torque(p: np.ndarray, x: np.ndarray, t_cmd: float, theta: float, t_s: float) -> float:
    """Torque a geared motor delivers to the wheel over one sample [N·m] (Fig. 2.3)."""
    n, order, amp, gap, j_r = p[0], p[1], p[2], p[3], p[4]
    t_out = t_cmd + n * amp * np.sin(order * n * theta)  # ripple amplified by the gear
    if gap <= 0.0:
        return t_out
    half = 0.5 * gap
    g, v = x[X_GAP], x[X_GAP_RATE]
    pressing = (g >= half and t_out >= 0.0) or (g <= -half and t_out <= 0.0)
    if pressing:  # on a flank: the torque goes through
        x[X_GAP_RATE] = 0.0
        return t_out
    v += t_s * t_out / j_r  # crossing the gap: the motor side accelerates, nothing delivered
    g += t_s * v
    if g >= half:
        g, v = half, 0.0
    elif g <= -half:
        g, v = -half, 0.0
    x[X_GAP], x[X_GAP_RATE] = g, v
    return 0.0


@njit_step
def mr_damper_torque(p: np.ndarray, x: np.ndarray, t_cmd: float, omega: float, t_s: float) -> float:
    """Torque of the semi-active MR damper over one sample [N·m], (2.1)."""
    c0, c1, a0, a1, delta, beta, gamma, n_exp, i_max = (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8]
    )  # fmt: skip
    current = 0.0
    if t_cmd * omega > 0.0:  # only a torque against the motion can be made
        current = i_max * min(1.0, abs(t_cmd) / (a1 * i_max))
    z = x[X_Z]
    az = abs(z)
    z_dot = delta * omega - beta * omega * az**n_exp - gamma * abs(omega) * z * az ** (n_exp - 1.0)
    x[X_Z] = z + t_s * z_dot  # (2.1)
    return (c0 + c1 * current) * omega + (a0 + a1 * current) * z  # (2.1) with k = f_0 = 0


@njit_step
def actuator_torque(
    kind: int, p: np.ndarray, x: np.ndarray, t_cmd: float, theta: float, omega: float, t_s: float
) -> float:
    """The torque the hand-wheel actuator ``kind`` (``ACT_*``) delivers for a command [N·m]."""
    if kind == ACT_GEARED:
        return geared_torque(p, x, t_cmd, theta, t_s)
    if kind == ACT_MR:
        return mr_damper_torque(p, x, t_cmd, omega, t_s)
    return t_cmd
