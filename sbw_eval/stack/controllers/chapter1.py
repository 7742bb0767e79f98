"""The author's earlier feel controllers of chapter 1, as baselines.

Both read a column-torque sensor (``SIG_TORQUE_SEN``:
:class:`sbw_eval.stack.controllers.TorqueSensorParams`, quantized like the
angle sensor) and use the steering model of chapter 3 as the *target*:
``T_d(θ, θ̇) = Σ a_i f_i(θ) + a_20 (θ − θ_0) + Σ b_i f_i(θ̇) + b_31 sat(F_sen θ̇)``
((3.2), (3.4), (3.11); the feedforward (6.1) at ρ = 1).  Motor torque
``T_mot`` acts against the driver, ``J θ̈ = T_sw − T_mot − …`` (2.2).

``torque-feedback-smc`` — torque-error adaptive sliding-mode control after
Lee, Chang et al. (2017) and Lee, Kim et al. (2018): the measured driver
torque is made to track the target torque,
``e = T_sen − T_d(θ_sen, ω_IIR)``,
``T_mot = T_d − k_p e − K̂ sat(e/Φ)``, ``dK̂/dt = η |e|`` projected onto
``[0, K_max]``.  Its error is defined by the hand: with the hands off the
sensor reads nothing, ``e = −T_d`` whatever the wheel does, and the
adaptation only winds up — the text says it "does not guarantee convergence
in the hands-off simulation" (chapter 1).

``admittance`` — angle-error admittance control after Lee, Yi et al. (2020),
Fig. 1.1: the measured torque drives the target model,
``J_d θ̈_d + B_d θ̇_d + T_d(θ_d, θ̇_d) = T_sen`` (semi-implicit Euler at the
loop rate), whose angle the wheel tracks with a PD law
``T_mot = K_p (θ_sen − θ_d) + K_d (ω_IIR − θ̇_d)``.  Hands off, the target
model itself returns to its rest and the wheel follows it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbw_eval.stack.controllers.interface import (
    SIG_A_SUM,
    SIG_B_SUM,
    SIG_F_SEN,
    SIG_OMEGA_IIR,
    SIG_SAMPLE_TIME,
    SIG_THETA0,
    SIG_THETA_SEN,
    SIG_TORQUE_SEN,
    FeelController,
)
from sbw_eval.stack.jit import njit_step
from sbw_eval.stack.steering_model import (
    damping_torque_sum,
    friction_torque,
    stiffness_torque_sum,
)
from sbw_eval.validation import in_range, non_negative


@njit_step
def target_torque(
    theta: float, rate: float, theta0: float, a: np.ndarray, b: np.ndarray, sig: np.ndarray
) -> float:
    """The target steering model's torque ``T_d(θ, θ̇)`` [N·m], (3.2), (3.4), (3.11)."""
    return (
        stiffness_torque_sum(theta, theta0, a, sig[SIG_A_SUM])
        + damping_torque_sum(rate, b, sig[SIG_B_SUM])
        + friction_torque(rate, b, sig[SIG_F_SEN])
    )


@dataclass(frozen=True, kw_only=True)
class TorqueFeedbackSmcParams:
    """Torque-error adaptive sliding-mode control (Lee et al. 2017, 2018).

    Attributes
    ----------
    proportional_gain
        ``k_p`` on the torque error [-], ≥ 0.
    switching_gain_nm
        Initial adaptive switching gain ``K̂(0)`` [N·m], ≥ 0.
    boundary_layer_nm
        ``Φ`` of ``sat(e/Φ)`` [N·m], > 0.
    adaptation_rate_per_s
        ``η`` of ``dK̂/dt = η |e|`` [1/s], ≥ 0.
    gain_max_nm
        Projection bound ``K_max`` [N·m], ≥ ``switching_gain_nm``.
    """

    proportional_gain: float = 1.0
    switching_gain_nm: float = 0.2
    boundary_layer_nm: float = 0.1
    adaptation_rate_per_s: float = 5.0
    gain_max_nm: float = 3.0

    def __post_init__(self) -> None:
        non_negative("proportional_gain", self.proportional_gain)
        non_negative("switching_gain_nm", self.switching_gain_nm)
        in_range("boundary_layer_nm", self.boundary_layer_nm, 0.0, 10.0, low_open=True)
        non_negative("adaptation_rate_per_s", self.adaptation_rate_per_s)
        in_range("gain_max_nm", self.gain_max_nm, self.switching_gain_nm, 50.0)


X_TF_GAIN, X_TF_STARTED = 0, 1
"""The torque-feedback controller's state: the adaptive gain ``K̂``, and 1 once it started."""


@njit_step
def torque_feedback_smc_step(
    sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray, x: np.ndarray
) -> tuple[float, float, float]:
    """One sample: ``T_mot = T_d − k_p e − K̂ sat(e/Φ)``, ``K̂ += T η |e|`` [N·m]."""
    if x[X_TF_STARTED] < 0.5:  # K̂ starts at the initial switching gain
        x[X_TF_GAIN] = p[1]
        x[X_TF_STARTED] = 1.0
    t_d = target_torque(sig[SIG_THETA_SEN], sig[SIG_OMEGA_IIR], sig[SIG_THETA0], a, b, sig)
    e = sig[SIG_TORQUE_SEN] - t_d  # torque error
    s = min(1.0, max(-1.0, e / p[2]))
    u = p[0] * e + x[X_TF_GAIN] * s
    x[X_TF_GAIN] = min(max(x[X_TF_GAIN] + sig[SIG_SAMPLE_TIME] * p[3] * abs(e), 0.0), p[4])
    return t_d - u, t_d, -u


@dataclass(frozen=True, kw_only=True)
class AdmittanceParams:
    """Angle-error admittance control (Lee, Yi et al. 2020, Fig. 1.1).

    Attributes
    ----------
    inertia_kgm2
        Target-model inertia ``J_d`` [kg·m²], > 0.
    damping_nms_per_rad
        Target-model damping ``B_d`` beside the model's own [N·m·s/rad], ≥ 0.
    stiffness_nm_per_rad
        Tracking gain ``K_p`` [N·m/rad], > 0.
    damping_gain_nms_per_rad
        Tracking gain ``K_d`` [N·m·s/rad], ≥ 0.
    """

    inertia_kgm2: float = 0.04
    damping_nms_per_rad: float = 0.2
    stiffness_nm_per_rad: float = 60.0
    damping_gain_nms_per_rad: float = 0.8

    def __post_init__(self) -> None:
        in_range("inertia_kgm2", self.inertia_kgm2, 0.0, 10.0, low_open=True)
        non_negative("damping_nms_per_rad", self.damping_nms_per_rad)
        in_range("stiffness_nm_per_rad", self.stiffness_nm_per_rad, 0.0, 1e4, low_open=True)
        non_negative("damping_gain_nms_per_rad", self.damping_gain_nms_per_rad)


"""``torque-feedback-smc`` state: ``K̂`` [N·m], 1 once started at ``K̂(0)``."""
X_AD_ANGLE, X_AD_RATE, X_AD_STARTED = 0, 1, 2
"""``admittance`` state: ``θ_d`` [rad], ``θ̇_d`` [rad/s], 1 once started at ``θ_sen``."""


@njit_step
def admittance_step(
    sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray, x: np.ndarray
) -> tuple[float, float, float]:
    """One sample: target model driven by the sensed torque, then PD angle tracking [N·m]."""
    theta = sig[SIG_THETA_SEN]
    if x[X_AD_STARTED] < 0.5:  # the target starts where the wheel is held
        x[X_AD_ANGLE] = theta
        x[X_AD_RATE] = 0.0
        x[X_AD_STARTED] = 1.0
    th_d, w_d = x[X_AD_ANGLE], x[X_AD_RATE]
    t_model = target_torque(th_d, w_d, sig[SIG_THETA0], a, b, sig)
    acc = (sig[SIG_TORQUE_SEN] - t_model - p[1] * w_d) / p[0]  # target model (admittance)
    w_d += sig[SIG_SAMPLE_TIME] * acc
    th_d += sig[SIG_SAMPLE_TIME] * w_d
    x[X_AD_ANGLE], x[X_AD_RATE] = th_d, w_d
    t_track = p[2] * (theta - th_d) + p[3] * (sig[SIG_OMEGA_IIR] - w_d)  # angle tracking
    return t_track, t_model, t_track - t_model


TORQUE_FEEDBACK_SMC = FeelController(
    name="torque-feedback-smc",
    step=torque_feedback_smc_step,
    params=TorqueFeedbackSmcParams(),
    state_size=2,
    uses_torque_sensor=True,
    description="torque-error adaptive sliding mode with a torque sensor (ch. 1; Lee 2017/18)",
)
ADMITTANCE = FeelController(
    name="admittance",
    step=admittance_step,
    params=AdmittanceParams(),
    state_size=3,
    uses_torque_sensor=True,
    description="target model -> desired angle, PD angle tracking (ch. 1, Fig. 1.1; Lee 2020)",
)
