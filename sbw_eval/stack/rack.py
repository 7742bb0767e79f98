r"""Rack system: plant (4.8), position sensor (4.11, 4.12) and tracking control (4.9, 4.10).

Everything is in rack-steer coordinates (SPEC 2): the rack position ``x_r``
is expressed as the equivalent steering-wheel angle ``θ_r = G_r x_r`` [rad]
and rack torques are in [N·m].

Plant
-----
.. math:: T_m = M_r \\ddot\\theta_r + b_r \\dot\\theta_r
          + F_r \\operatorname{sgn}(\\dot\\theta_r) + T_{load}

``T_load`` is the lateral (tyre) load, ``K_r θ_r`` in the estimator's model
(4.8) but the truth vehicle's rack load in the harness.  The rack is the same
second-order stick-slip body as the hand wheel, so :func:`rack_substep` reuses
:func:`sbw_eval.stack.plant.plant_substep` with the net torque
``T_m - T_load``: a rack at rest with ``|T_m - T_load| <= F_r`` stays exactly
at rest.

Sensor
------
The motor position sensor quantizes the rack steer to ``Δ_r`` and holds it
over the sample (4.11); the velocity is the backward finite difference
(4.12) of the quantized angle, low-pass filtered by the same first-order IIR
filter as the hand-wheel chain (5.3) — the raw difference has a quantum of
``Δ_r / T`` (1.75 rad/s at 0.1 deg and 1 ms) and is unusable on its own.

Tracking control
----------------
Adaptive sliding-mode control after Kim et al. (2020), (4.9, 4.10).  With the
tracking error ``e = θ_sen - θ_d`` and the sliding surface
``s = ė + λ e`` [rad/s]:

.. math:: T_m = \\hat M_r (\\ddot\\theta_d - λ \\dot e) + \\hat b_r \\hat{\\dot\\theta}_r
          + \\hat F_r \\operatorname{sgn}_ε(\\hat{\\dot\\theta}_r) + \\hat k_r θ_{sen}
          - K \\operatorname{sat}(s / Φ)

          \\dot{\\hat k}_r = -\\frac{λ}{\\hat M_r ρ} s \\, θ_{sen}

The printed (4.9) reads ``-(x_r/λ) ė_r``; the term that makes
``M_r ṡ = (k̂_r - K_r) θ_r - K sat(s/Φ)`` (and with it the Lyapunov function
``½ M_r s² + ½ (M_r ρ / λ) k̃²`` behind (4.10)) is ``-M_r λ ė``, used here.
Choices beyond the dissertation, each documented on :class:`SmcParams`:

* boundary layer: ``sat(s/Φ)`` instead of ``sgn(s)``, so inside ``|s| < Φ``
  the switching term is the linear feedback ``(K/Φ) s`` and the control does
  not chatter on the quantized sensor; the steady error is then bounded by
  ``Φ/λ`` rather than zero;
* friction compensation uses ``sat(θ̇̂/ε)`` (a smoothed sign) of the filtered
  velocity estimate, because the sign of a quantized, filtered velocity flips
  at random near standstill and would inject ``±F_r`` noise;
* the adaptation is integrated by explicit Euler over the sample and
  projected onto ``[0, k_max]`` (for a scalar parameter this is clipping);
* the motor torque is saturated at ``±T_max``;
* the reference is the hand-wheel angle times a steering ratio (1 in
  rack-steer coordinates, the default); a speed-variable ratio is passed in
  per sample by the caller, its rate of change is neglected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbw_eval.stack.jit import njit
from sbw_eval.stack.plant import plant_substep
from sbw_eval.stack.sensors import DEG, quantize, sense_and_filter
from sbw_eval.stack.steering_model import saturate
from sbw_eval.validation import in_range, non_negative, positive, positive_int


@dataclass(frozen=True, kw_only=True)
class RackParams:
    """Rack plant, actuator and position sensor (SPEC 3.5 prototype values).

    Attributes
    ----------
    inertia_kgm2
        Rack-steer inertia ``M_r`` [kg·m²].
    damping_nms_per_rad
        Viscous damping ``b_r`` [N·m·s/rad].
    friction_nm
        Coulomb friction ``F_r`` [N·m].
    resolution_rad
        Position-sensor resolution ``Δ_r`` in rack steer [rad]; default
        0.1 deg, the value of the dissertation's Figure 4.5.
    sample_time_s
        Sensor and controller sampling period ``T`` [s]; default 1 ms.
    iir_gamma
        IIR coefficient ``γ`` of the velocity filter [-], in [0, 1).
    torque_limit_nm
        Motor torque limit ``T_max`` in rack-steer coordinates [N·m].
    substeps
        Plant integration sub-steps per controller sample [-], 1 … 1000.
    """

    inertia_kgm2: float = 0.05
    damping_nms_per_rad: float = 0.3
    friction_nm: float = 2.0
    resolution_rad: float = 0.1 * DEG
    sample_time_s: float = 1e-3
    iir_gamma: float = 0.93
    torque_limit_nm: float = 100.0
    substeps: int = 20

    def __post_init__(self) -> None:
        positive("inertia_kgm2", self.inertia_kgm2)
        non_negative("damping_nms_per_rad", self.damping_nms_per_rad)
        non_negative("friction_nm", self.friction_nm)
        positive("resolution_rad", self.resolution_rad)
        in_range("sample_time_s", self.sample_time_s, 0.0, 1.0, low_open=True)
        in_range("iir_gamma", self.iir_gamma, 0.0, 1.0, high_open=True)
        positive("torque_limit_nm", self.torque_limit_nm)
        positive_int("substeps", self.substeps, 1, 1000)

    def as_array(self) -> np.ndarray:
        """Return ``[M_r, b_r, F_r]`` for the compiled kernels."""
        return np.array([self.inertia_kgm2, self.damping_nms_per_rad, self.friction_nm])


@dataclass(frozen=True, kw_only=True)
class SmcParams:
    """Adaptive sliding-mode rack position control, (4.9, 4.10).

    Attributes
    ----------
    lambda_per_s
        Sliding-surface slope ``λ`` [1/s] (inverse time constant of the error
        dynamics on ``s = 0``).
    switching_gain_nm
        Sliding-mode gain ``K`` [N·m].
    boundary_layer_rad_s
        Boundary-layer width ``Φ`` of ``sat(s/Φ)`` [rad/s]; inside it the
        switching term is the linear feedback ``(K/Φ) s``.
    adaptation_rho
        Adaptation design value ``ρ`` of (4.10)
        [rad⁴/(N²·m²·s³)]; the adaptation gain is ``λ / (M̂_r ρ)``.
    stiffness_max_nm_per_rad
        Upper projection bound ``k_max`` of ``k̂_r`` [N·m/rad]; the lower
        bound is 0.
    friction_velocity_rad_s
        Width ``ε`` of the smoothed sign ``sat(θ̇̂/ε)`` of the friction
        compensation [rad/s].
    model_inertia_kgm2, model_damping_nms_per_rad, model_friction_nm
        The controller's nominal rack model ``M̂_r`` [kg·m²], ``b̂_r``
        [N·m·s/rad], ``F̂_r`` [N·m] (default: the plant's prototype values).
    ratio
        Reference ratio [-]: ``θ_d = ratio · θ_sw``; 1 in rack-steer
        coordinates.
    """

    lambda_per_s: float = 10.0
    switching_gain_nm: float = 2.0
    boundary_layer_rad_s: float = 0.25
    adaptation_rho: float = 0.5
    stiffness_max_nm_per_rad: float = 500.0
    friction_velocity_rad_s: float = 0.05
    model_inertia_kgm2: float = 0.05
    model_damping_nms_per_rad: float = 0.3
    model_friction_nm: float = 2.0
    ratio: float = 1.0

    def __post_init__(self) -> None:
        positive("lambda_per_s", self.lambda_per_s)
        positive("switching_gain_nm", self.switching_gain_nm)
        positive("boundary_layer_rad_s", self.boundary_layer_rad_s)
        positive("adaptation_rho", self.adaptation_rho)
        positive("stiffness_max_nm_per_rad", self.stiffness_max_nm_per_rad)
        positive("friction_velocity_rad_s", self.friction_velocity_rad_s)
        positive("model_inertia_kgm2", self.model_inertia_kgm2)
        non_negative("model_damping_nms_per_rad", self.model_damping_nms_per_rad)
        non_negative("model_friction_nm", self.model_friction_nm)
        positive("ratio", self.ratio)

    def as_array(self) -> np.ndarray:
        """Return the gains in the order :func:`smc_step` takes them.

        ``[λ, K, Φ, ρ, k_max, ε, M̂_r, b̂_r, F̂_r, ratio]``.
        """
        return np.array(
            [
                self.lambda_per_s,
                self.switching_gain_nm,
                self.boundary_layer_rad_s,
                self.adaptation_rho,
                self.stiffness_max_nm_per_rad,
                self.friction_velocity_rad_s,
                self.model_inertia_kgm2,
                self.model_damping_nms_per_rad,
                self.model_friction_nm,
                self.ratio,
            ]
        )


@njit
def rack_substep(
    theta_r: float,
    omega_r: float,
    motor_torque: float,
    load_torque: float,
    inertia: float,
    damping: float,
    friction: float,
    h: float,
) -> tuple[float, float]:
    """Advance the rack by one sub-step of length ``h``, (4.8).

    Parameters
    ----------
    theta_r, omega_r
        Rack steer [rad] and its rate [rad/s] at the start of the sub-step.
    motor_torque
        Motor torque ``T_m`` in rack-steer coordinates [N·m].
    load_torque
        Lateral load [N·m], same sign as ``K_r θ_r`` (opposes the motor).
    inertia, damping, friction
        ``M_r`` [kg·m²], ``b_r`` [N·m·s/rad], ``F_r`` [N·m].
    h
        Sub-step length [s].

    Returns
    -------
    tuple of float
        Rack steer [rad] and rate [rad/s] at the end of the sub-step.
    """
    # (4.8): M_r θ̈ + b_r θ̇ + F_r sgn(θ̇) = T_m - T_load, stick-slip as the hand wheel
    return plant_substep(
        theta_r, omega_r, motor_torque - load_torque, inertia, damping, friction, h
    )


@njit
def rack_sensor_step(
    theta_r: float,
    sensed_prev: float,
    omega_est_prev: float,
    resolution: float,
    sample_time: float,
    gamma: float,
) -> tuple[float, float]:
    """Sample the rack position sensor and update the velocity estimate.

    Parameters
    ----------
    theta_r
        True rack steer at the sampling instant [rad].
    sensed_prev
        Previous quantized sample [rad].
    omega_est_prev
        Previous filtered velocity estimate [rad/s].
    resolution
        Sensor resolution ``Δ_r`` [rad].
    sample_time
        Sampling period ``T`` [s].
    gamma
        IIR coefficient [-].

    Returns
    -------
    tuple of float
        Quantized rack steer [rad] and filtered velocity estimate [rad/s].
    """
    return sense_and_filter(
        theta_r, sensed_prev, omega_est_prev, resolution, 1.0 / resolution, 1.0 / sample_time, gamma
    )  # (4.11), (4.12), (5.3)


@njit
def smc_step(
    ref: float,
    ref_rate: float,
    ref_accel: float,
    theta_sen: float,
    omega_est: float,
    k_hat: float,
    gains: np.ndarray,
    torque_limit: float,
    sample_time: float,
) -> tuple[float, float]:
    """One sample of the adaptive sliding-mode rack position control.

    Parameters
    ----------
    ref, ref_rate, ref_accel
        Reference (hand-wheel) angle [rad], rate [rad/s] and acceleration
        [rad/s²]; multiplied by the ratio in ``gains``.
    theta_sen
        Quantized rack steer [rad].
    omega_est
        Filtered rack-steer velocity estimate [rad/s].
    k_hat
        Adaptive equivalent stiffness ``k̂_r`` before this sample [N·m/rad].
    gains
        :meth:`SmcParams.as_array` (a per-sample speed-variable ratio may be
        written into its last entry by the caller).
    torque_limit
        Motor torque limit ``T_max`` [N·m].
    sample_time
        Controller sampling period ``T`` [s].

    Returns
    -------
    tuple of float
        Saturated motor torque [N·m] and ``k̂_r`` after this sample [N·m/rad].
    """
    lam = gains[0]
    k_sw = gains[1]
    phi = gains[2]
    rho = gains[3]
    k_max = gains[4]
    eps = gains[5]
    m_hat = gains[6]
    b_hat = gains[7]
    f_hat = gains[8]
    ratio = gains[9]
    theta_d = ratio * ref
    e = theta_sen - theta_d
    e_dot = omega_est - ratio * ref_rate
    s = e_dot + lam * e  # sliding surface
    torque = (
        m_hat * (ratio * ref_accel - lam * e_dot)  # (4.9) inertia and error dynamics
        + b_hat * omega_est
        + f_hat * saturate(omega_est / eps)  # (4.9) F_r sgn(θ̇), smoothed
        + k_hat * theta_sen  # (4.9) adaptive equivalent stiffness
        - k_sw * saturate(s / phi)  # (4.9) boundary layer instead of sgn(s)
    )
    torque = min(max(torque, -torque_limit), torque_limit)
    k_new = k_hat - sample_time * s * theta_sen * lam / (m_hat * rho)  # (4.10)
    k_new = min(max(k_new, 0.0), k_max)  # projection onto [0, k_max]
    return torque, k_new


@njit
def simulate_spring_tracking(
    ref: np.ndarray,
    ref_rate: np.ndarray,
    ref_accel: np.ndarray,
    stiffness: float,
    plant: np.ndarray,
    sensor: np.ndarray,
    gains: np.ndarray,
    torque_limit: float,
    substeps: int,
    k_hat0: float,
    theta0: float,
) -> np.ndarray:
    """Closed-loop rack tracking against a linear spring load ``K θ_r``.

    Parameters
    ----------
    ref, ref_rate, ref_accel
        Reference samples [rad], [rad/s], [rad/s²], one per controller sample.
    stiffness
        True load stiffness ``K`` [N·m/rad], unknown to the controller.
    plant
        :meth:`RackParams.as_array`.
    sensor
        ``[Δ_r [rad], T [s], γ [-]]``.
    gains
        :meth:`SmcParams.as_array`.
    torque_limit
        Motor torque limit [N·m].
    substeps
        Plant sub-steps per sample [-].
    k_hat0
        Initial ``k̂_r`` [N·m/rad].
    theta0
        Initial rack steer [rad] (at rest).

    Returns
    -------
    numpy.ndarray
        ``(n, 5)`` history: rack steer [rad], rate [rad/s], sensed rack steer
        [rad], motor torque [N·m], ``k̂_r`` [N·m/rad] at the end of each sample.
    """
    n = ref.shape[0]
    out = np.empty((n, 5))
    resolution = sensor[0]
    t_s = sensor[1]
    gamma = sensor[2]
    h = t_s / substeps
    theta = theta0
    omega = 0.0
    sensed = quantize(theta0, resolution)
    omega_est = 0.0
    k_hat = k_hat0
    for i in range(n):
        sensed, omega_est = rack_sensor_step(theta, sensed, omega_est, resolution, t_s, gamma)
        torque, k_hat = smc_step(
            ref[i], ref_rate[i], ref_accel[i], sensed, omega_est, k_hat, gains, torque_limit, t_s
        )
        for _ in range(substeps):
            theta, omega = rack_substep(
                theta, omega, torque, stiffness * theta, plant[0], plant[1], plant[2], h
            )
        out[i, 0] = theta
        out[i, 1] = omega
        out[i, 2] = sensed
        out[i, 3] = torque
        out[i, 4] = k_hat
    return out
