r"""Stability of the sampled rack position loop: sensor, SMC (4.9, 4.10), rack (4.8), tyre load.

Chapter 5's passivity conditions cover the hand-wheel chain only.  The rack
follows the hand wheel through its own sampled loop — the rack angle sensor
(4.11) at period ``N T`` and resolution ``Δ_r``, its velocity estimate (4.12)
with the IIR filter (5.3), the adaptive sliding-mode control (4.9, 4.10)
computed every kernel sample ``T`` on the held measurements, and the rack
plant (4.8) under the tyre load.  This module linearises that loop about a
steady operating point and returns a discrete-time stability margin.

Mechanism
---------
The adaptation (4.10) ``k̂̇_r = −λ s θ_sen / (M̂_r ρ)`` and the adaptive term
``k̂_r θ_sen`` of (4.9) form, about a rack steer ``θ_0 ≠ 0``, an integral
feedback of the sliding variable with the gain ``λ θ_0² / (M̂_r ρ)``: a
stiffness that grows with the *square* of the steer.  At low speed the same
lateral acceleration needs a large steer (``θ ∝ L/v²``), and a slow rack
sensor stretches the velocity filter's time constant to ``N T/(1 − γ)``
(27 ms at 250 Hz and γ = 0.85, 6.7 ms at 1 kHz): the loop's phase margin
goes and the rack oscillates with growing amplitude, which raises ``θ_0``
further.  Through the virtual spring the hand wheel is dragged along and the
feel's energy balance breaks, while (5.33a)/(5.35) — which see the hand-wheel
chain only — still hold.

Linearised sampled loop
-----------------------
Deviation state at kernel sample ``h`` (the reference held: the hand wheel is
an exogenous input to this loop):
``z = [θ, ω, θ_s, ω̂, k̃]`` — rack steer and rate, held sensor angle, held
filtered velocity estimate, adaptive-stiffness deviation.

* (R.1) sensor update at ``h mod N = 0`` (4.11, 4.12, 5.3), quantization
  removed: ``θ_s⁺ = θ``, ``ω̂⁺ = γ ω̂ + (1 − γ)(θ − θ_s)/(N T)``; held
  otherwise.
* (R.2) control (4.9) with ``θ_d`` fixed, the boundary layer's linear gain
  ``κ K/Φ`` (``κ = 1`` inside the layer; the describing function of
  ``sat`` lies in ``(0, 1]``), the smoothed friction sign's slope ``F̂_r/ε``
  (active while ``|ω̂| < ε``, ``c_f = 1``; ``c_f = 0`` while the rack moves)
  and ``k̂_r = k_0 + k̃``:
  ``s = ω̂ + λ θ_s``,
  ``T_m = (b̂_r − M̂_r λ + c_f F̂_r/ε) ω̂ + k_0 θ_s + θ_0 k̃ − κ (K/Φ) s``.
* (R.3) adaptation (4.10), explicit Euler as in the kernel, linearised at
  ``s_0 = 0``: ``k̃⁺ = k̃ − T λ θ_0 s / (M̂_r ρ)`` (0 for a controller that
  does not adapt ``k̂_r``).
* (R.4) rack plant (4.8) under the linearised tyre load ``T_load = K̄_r(v) θ``
  (the stack's own lateral-load model,
  :class:`sbw_eval.stack.lateral_load.LateralLoadModel`; its tyre damping
  ``b̄_t(v)`` is left out: it is a fit at the 0.3 Hz weave of the vehicle's
  lateral-dynamics lag, not a damping at the loop's 10–30 Hz modes, and with
  it the analysis called every 250 Hz run at 80 km/h unstable, where
  ``b̄_t < 0``, and the position-error baseline's broken 250 Hz runs at
  20 km/h stable, where ``b̄_t > 0``), Coulomb friction
  removed (its incremental gain is 0 while sliding), the motor torque held
  over the sample (zero-order hold), discretised exactly:
  ``[θ, ω]⁺ = e^{A T} [θ, ω] + ∫₀ᵀ e^{A τ} dτ B T_m`` with
  ``A = [[0, 1], [−K̄_r/M_r, −b_r/M_r]]``, ``B = [0, 1/M_r]``.
  ``k_0`` is the steady adapted value ``K̄_r(v)`` (0 without adaptation).
* (R.5) one sensor period maps ``z`` by ``P = H^{N−1} U`` with ``U`` the
  sample with an update and ``H`` one without.  The loop is stable when the
  spectral radius ``r(P) < 1``; the margin is the slowest decay rate
  ``σ = −ln r(P) / (N T)`` [1/s] (negative: the growth rate).
* (R.6) the verdict takes the least ``σ`` over the operating set: the rack
  steer ``θ_0 ∈ {0, θ_op(v)}``, ``c_f ∈ {0, 1}`` and ``κ ∈`` :data:`SAT_GAINS`;
  ``θ_op(v)`` is the steady-turn rack steer at the design lateral
  acceleration :attr:`RackLoopBounds.lateral_acc_mps2` by the linear
  bicycle model, ``N (L/v² + K_us) a_y`` (capped at
  :attr:`RackLoopBounds.max_rack_steer_rad`).
* (R.7) quantization: the resolution ``Δ_r`` enters the linear loop only as
  a bounded disturbance; a quantizer in a stable loop causes at most a
  limit cycle of a few quanta.  Its velocity quantum ``(1 − γ) Δ_r / (N T)``
  through the damping gain bounds the torque ripple it injects, reported as
  :attr:`RackLoopResult.quantization_torque_nm`; it does not move the
  verdict.

* (R.8) gain schedule (:func:`schedule_rack_gains`, stable by design).  For a
  rack sensor slower than the loop (``N > 1``) the IIR coefficient becomes
  ``γ_N = γ^N`` — the same filter time constant in seconds, ``T/(1 − γ)``
  per kernel sample, instead of one ``N`` times longer — and the adaptation
  design value ``ρ`` is raised for the run's lowest speed until (R.6) holds:
  since ``k̃`` enters (R.2) with ``θ_0`` and (R.3) with ``θ_0/ρ``, the loop
  depends on ``θ_0²/ρ`` only, so a larger ``ρ`` is exactly a smaller
  operating steer for the adaptive mode.  At ``N = 1`` nothing changes (the
  default configurations keep their numbers bit for bit); a loop that is
  unstable at ``θ_0 = 0`` cannot be mended by ``ρ`` and stays flagged.

* (R.9) the whole-loop verdict (:class:`LoopVerdict`) is ``stable`` only when
  (R.6) is positive **and** the controller's hand-wheel torque renders the
  steering model whose passivity (5.33a), (5.35) describe
  (:attr:`~sbw_eval.stack.controllers.FeelController.renders_steering_model`,
  :attr:`RackLoopDesign.rendering_certified`).  A rendering those margins do
  not cover — the baselines' low-passed rack motor torque or gain on the
  rack–wheel error, a plug-in that does not declare the flag — is certified
  by nothing here: its verdict is ``unstable`` with the reason
  :data:`RENDERING_NOT_COVERED`, whatever its rack loop's margin (which is
  still reported as computed).

Sign convention of every margin here: positive is stable.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import expm
from threadpoolctl import ThreadpoolController

from sbw_eval.errors import ParameterError
from sbw_eval.stack.lateral_load import LateralLoadModel
from sbw_eval.stack.rack import RackParams, SmcParams
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.validation import finite, in_range, positive, positive_int

if TYPE_CHECKING:
    from sbw_eval.stack.simulate import SbwConfig

SAT_GAINS = (1.0,)
"""Describing-function gains ``κ`` of ``sat(s/Φ)`` tried by (R.6) [-]: the boundary
layer's linear gain (the loop's small-signal behaviour about the operating point;
a smaller ``κ`` together with ``c_f = 1`` describes a rack both saturating its
switching term and standing still, which does not persist)."""
N_STATES = 5
"""Size of the sampled loop's state ``[θ, ω, θ_s, ω̂, k̃]`` (R.1)–(R.4)."""
STABLE, UNSTABLE = "stable", "unstable"
"""The two verdicts."""
RENDERING_NOT_COVERED = "rendering not covered by the passivity analysis (5.33a), (5.35)"
"""The reason (R.9) gives for a controller whose rendering the margins do not describe."""


@dataclass(frozen=True, kw_only=True)
class RackLoopBounds:
    """Operating set of the rack loop's verdict (R.6).

    Attributes
    ----------
    lateral_acc_mps2
        Design lateral acceleration whose steady-turn rack steer is the
        operating steer ``θ_op(v)`` [m/s²], > 0; default 0.4 g: above the
        0.3 g of the studies' weaves and the 4 m/s² of ordinary driving.
    max_rack_steer_rad
        Cap of ``θ_op`` [rad] (rack steer; the default car's lock is about
        1.5 turns of the hand wheel), > 0.
    """

    lateral_acc_mps2: float = 0.4 * 9.81
    max_rack_steer_rad: float = 3.0 * math.pi

    def __post_init__(self) -> None:
        in_range("lateral_acc_mps2", self.lateral_acc_mps2, 0.0, 20.0, low_open=True)
        in_range("max_rack_steer_rad", self.max_rack_steer_rad, 0.0, 20.0, low_open=True)


@dataclass(frozen=True, kw_only=True)
class RackLoopDesign:
    """Everything the verdict needs, taken from a configuration before a run.

    Attributes
    ----------
    rack
        Rack plant and its nominal sensor (``iir_gamma``, ``sample_time_s`` = ``T``).
    smc
        Rack position control (4.9, 4.10).
    period_samples
        Rack-sensor update period ``N`` [kernel samples], 1 … 100.
    resolution_rad
        Rack-sensor resolution ``Δ_r`` [rad], > 0 (the fitted sensor's).
    adapts
        Whether the controller adapts ``k̂_r`` (4.10).
    load_model
        ``K̄_r(v)`` of the linearised tyre load (R.4).
    vehicle
        Car whose bicycle model gives ``θ_op(v)`` (R.6).
    bounds
        Operating set.
    rendering_certified
        Whether the controller's hand-wheel rendering is the steering model
        that (5.33a) and (5.35) describe (its ``renders_steering_model``);
        ``False`` makes the whole-loop verdict ``unstable`` (R.9).
    """

    rack: RackParams
    smc: SmcParams
    period_samples: int = 1
    resolution_rad: float
    adapts: bool = True
    load_model: LateralLoadModel
    vehicle: VehicleParams
    bounds: RackLoopBounds = RackLoopBounds()
    rendering_certified: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.rendering_certified, bool | np.bool_):
            raise ParameterError(
                "rendering_certified", f"must be true or false, got {self.rendering_certified!r}"
            )
        positive_int("period_samples", self.period_samples, 1, 100)
        finite("resolution_rad", self.resolution_rad)
        positive("resolution_rad", self.resolution_rad)

    @classmethod
    def from_config(cls, config: SbwConfig, bounds: RackLoopBounds | None = None) -> RackLoopDesign:
        """The rack loop of a whole-vehicle configuration, its rack-sensor fault included.

        A sensor that switches later (``from_s``) is judged by the degraded one.
        The controller is the one the run resolves
        (:meth:`~sbw_eval.stack.simulate.SbwConfig.feel_controller`, nothing
        else imported or called); its rendering is certified (R.9) only when
        it declares ``renders_steering_model`` (a plug-in that leaves the
        default is not; a flag that is not a bool is refused where the
        controller is declared, :class:`~sbw_eval.stack.controllers.FeelController`).
        """
        fault = config.faults.rack_sensor
        res = config.rack.resolution_rad if fault.resolution_rad is None else fault.resolution_rad
        controller = config.feel_controller()
        return cls(
            rack=config.rack,
            smc=config.smc,
            period_samples=fault.period_samples,
            resolution_rad=res,
            adapts=controller.adapts_rack_stiffness,
            load_model=config.lateral_load(),
            vehicle=config.vehicle,
            bounds=bounds if bounds is not None else RackLoopBounds(),
            rendering_certified=bool(controller.renders_steering_model),
        )

    def operating_steer_rad(self, speed_mps: float) -> float:
        """``θ_op(v)``: steady-turn rack steer at the design lateral acceleration (R.6) [rad]."""
        v = in_range("speed_mps", speed_mps, 0.0, 100.0)
        p = self.vehicle
        if v <= 0.5:
            return self.bounds.max_rack_steer_rad
        delta = (p.wheelbase_m / v**2 + p.understeer_gradient_rad_s2_per_m()) * (
            self.bounds.lateral_acc_mps2
        )
        return float(min(self.bounds.max_rack_steer_rad, p.steering_ratio * abs(delta)))


@dataclass(frozen=True)
class RackLoopResult:
    """Margin and verdict of the rack loop at one speed.

    Attributes
    ----------
    margin_per_s
        Least decay rate ``σ`` (R.5, R.6) over the operating set [1/s]; < 0
        is the growth rate of the worst mode.
    spectral_radius
        ``r(P)`` of that worst case [-] (per sensor period).
    theta0_rad, friction_slope, sat_gain
        The operating point of the worst case: ``θ_0`` [rad], ``c_f`` [-], ``κ`` [-].
    operating_steer_rad
        ``θ_op(v)`` [rad].
    quantization_torque_nm
        Torque ripple bound of the velocity quantum (R.7) [N·m].
    """

    margin_per_s: float
    spectral_radius: float
    theta0_rad: float
    friction_slope: float
    sat_gain: float
    operating_steer_rad: float
    quantization_torque_nm: float

    @property
    def verdict(self) -> str:
        """The rack loop's own: ``stable`` when the margin is positive, else ``unstable``.

        Not the whole loop's (R.9): :class:`LoopVerdict` adds the rendering.
        """
        return STABLE if self.margin_per_s > 0.0 else UNSTABLE

    def to_dict(self) -> dict[str, Any]:
        """The rack loop's JSON keys (:meth:`LoopVerdict.to_dict` adds the whole verdict)."""
        return {
            "rack_loop_verdict": self.verdict,
            "min_rack_loop_margin": self.margin_per_s,
            "rack_loop_spectral_radius": self.spectral_radius,
            "rack_loop_theta0_rad": self.theta0_rad,
            "rack_loop_operating_steer_rad": self.operating_steer_rad,
            "rack_loop_quantization_torque_nm": self.quantization_torque_nm,
        }


@dataclass(frozen=True)
class LoopVerdict:
    """The whole-loop verdict (R.9): the rack loop's margin and the rendering's coverage.

    Attributes
    ----------
    rack_loop
        The rack loop's result (R.6), ``None`` where there was no finite speed
        to judge it at (then ``unstable``).
    rendering_certified
        :attr:`RackLoopDesign.rendering_certified` of the design judged.
    """

    rack_loop: RackLoopResult | None
    rendering_certified: bool = True

    @property
    def margin_per_s(self) -> float:
        """The rack loop's margin ``σ`` [1/s] (NaN without a result), whatever the rendering."""
        return math.nan if self.rack_loop is None else self.rack_loop.margin_per_s

    @property
    def reasons(self) -> tuple[str, ...]:
        """Why the loop is not certified: empty when ``stable``."""
        out: list[str] = []
        if self.rack_loop is None:
            out.append("rack loop not judged (no finite speed)")
        elif self.rack_loop.verdict != STABLE:
            out.append(f"rack loop margin {self.rack_loop.margin_per_s:.1f} 1/s")
        if not self.rendering_certified:
            out.append(RENDERING_NOT_COVERED)
        return tuple(out)

    @property
    def verdict(self) -> str:
        """``stable`` when the rack loop's margin is positive and the rendering covered."""
        return UNSTABLE if self.reasons else STABLE

    @property
    def reason(self) -> str:
        """:attr:`reasons` joined with ``"; "`` (``""`` when ``stable``)."""
        return "; ".join(self.reasons)

    def to_dict(self) -> dict[str, Any]:
        """JSON keys of ``sbw-eval passivity --json``: the verdict, its reason, the rack loop's."""
        loop = {} if self.rack_loop is None else self.rack_loop.to_dict()
        return {
            "loop_verdict": self.verdict,
            "loop_verdict_reason": self.reason,
            "min_rack_loop_margin": self.margin_per_s,
            **loop,
        }


def judge_loop(design: RackLoopDesign, result: RackLoopResult | None) -> LoopVerdict:
    """The whole-loop verdict (R.9) of ``design`` with its rack loop's ``result``.

    Parameters
    ----------
    design
        The loop judged (its :attr:`~RackLoopDesign.rendering_certified`).
    result
        :func:`analyze_rack_loop` or :func:`min_margin_over_speeds` of
        ``design``; ``None`` where no speed could be judged.
    """
    return LoopVerdict(result, bool(design.rendering_certified))


def plant_zoh(
    inertia_kgm2: float, damping_nms_per_rad: float, stiffness_nm_per_rad: float, t_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``M θ̈ + b θ̇ + K θ = T_m`` over ``t_s`` (R.4).

    Returns
    -------
    tuple of numpy.ndarray
        ``(2, 2)`` state matrix and ``(2,)`` input vector of ``[θ, ω]``.
    """
    a = np.zeros((3, 3))
    a[0, 1] = 1.0
    a[1, 0] = -stiffness_nm_per_rad / inertia_kgm2
    a[1, 1] = -damping_nms_per_rad / inertia_kgm2
    a[1, 2] = 1.0 / inertia_kgm2
    e = expm(a * t_s)  # the augmented exponential holds both e^{AT} and ∫ e^{Aτ} dτ B
    return e[:2, :2], e[:2, 2]


def period_map(
    design: RackLoopDesign,
    speed_mps: float,
    theta0_rad: float,
    friction_slope: float = 1.0,
    sat_gain: float = 1.0,
) -> np.ndarray:
    """The one-sensor-period transition matrix ``P`` of (R.5).

    ``(5, 5)``; ``(4, 4)`` without ``k̃`` where the adaptation gain of (R.3) is
    zero (no adaptation, or ``θ_0 = 0``).

    Parameters
    ----------
    design
        The rack loop.
    speed_mps
        Speed of the linearisation [m/s] (``K̄_r``).
    theta0_rad
        Operating rack steer ``θ_0`` [rad].
    friction_slope
        ``c_f`` of (R.2) [-], in [0, 1].
    sat_gain
        ``κ`` of (R.2) [-], in (0, 1].
    """
    r, g = design.rack, design.smc
    t = r.sample_time_s
    n = design.period_samples
    gamma = r.iir_gamma
    k_load = float(design.load_model.stiffness_nm_per_rad(speed_mps))
    phi, gam = plant_zoh(r.inertia_kgm2, r.damping_nms_per_rad, k_load, t)  # (R.4)
    lam = g.lambda_per_s
    k0 = k_load if design.adapts else 0.0
    k_lin = sat_gain * g.switching_gain_nm / g.boundary_layer_rad_s
    c_w = (
        g.model_damping_nms_per_rad
        - g.model_inertia_kgm2 * lam
        + friction_slope * g.model_friction_nm / g.friction_velocity_rad_s
        - k_lin
    )  # (R.2) gain on ω̂
    c_t = k0 - k_lin * lam  # (R.2) gain on θ_s
    c_k = theta0_rad  # (R.2) gain on k̃
    adapt = (
        t * lam * theta0_rad / (g.model_inertia_kgm2 * g.adaptation_rho) if design.adapts else 0.0
    )
    # control and plant over one sample, on the state after the sensor step
    ctrl = np.zeros((N_STATES, N_STATES))
    torque = np.array([0.0, 0.0, c_t, c_w, c_k])  # (R.2)
    ctrl[:2, :2] = phi
    ctrl[:2, :] += np.outer(gam, torque)  # (R.4)
    ctrl[2, 2] = ctrl[3, 3] = ctrl[4, 4] = 1.0
    ctrl[4, 2] = -adapt * lam  # (R.3): s = ω̂ + λ θ_s
    ctrl[4, 3] = -adapt
    sense = np.eye(N_STATES)  # (R.1)
    sense[2, :] = 0.0
    sense[2, 0] = 1.0
    inv_nt = 1.0 / (n * t)
    sense[3, :] = 0.0
    sense[3, 0] = (1.0 - gamma) * inv_nt
    sense[3, 2] = -(1.0 - gamma) * inv_nt
    sense[3, 3] = gamma
    period = ctrl @ sense  # the sample with an update
    if n > 1:
        period = np.linalg.matrix_power(ctrl, n - 1) @ period  # (R.5)
    if adapt == 0.0:
        # k̃ is then a constant offset, not a mode: its eigenvalue 1 is left out
        return period[: N_STATES - 1, : N_STATES - 1]
    return period


def spectral_radius(matrix: np.ndarray) -> float:
    """Largest eigenvalue modulus [-]."""
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def decay_rate_per_s(radius: float, period_s: float) -> float:
    """``σ = −ln r / (N T)`` (R.5) [1/s]; ``+inf`` for ``r = 0``."""
    if radius <= 0.0:
        return math.inf
    return -math.log(radius) / period_s


def analyze_rack_loop(design: RackLoopDesign, speed_mps: float) -> RackLoopResult:
    """Margin and verdict of the rack loop at one speed (R.6).

    A function of its arguments alone (both immutable), kept for the last
    :data:`ANALYSIS_CACHE_SIZE` of them: a batch worker judges the same
    configuration at the same speeds run after run (before the run and per
    segment), about 1 ms of CPU each time.

    Parameters
    ----------
    design
        The rack loop (:meth:`RackLoopDesign.from_config`).
    speed_mps
        Vehicle speed [m/s], 0 … 100.

    Returns
    -------
    RackLoopResult
        The least decay rate over ``θ_0 ∈ {0, θ_op(v)}``, ``c_f ∈ {0, 1}``,
        ``κ ∈`` :data:`SAT_GAINS`, with its operating point.
    """
    return _analyze_rack_loop(design, in_range("speed_mps", speed_mps, 0.0, 100.0))


ANALYSIS_CACHE_SIZE = 256
"""Results of :func:`analyze_rack_loop` kept per process (one per design and speed) [-]."""


@functools.cache
def _blas() -> ThreadpoolController:
    """The process's BLAS thread pools (scanned once, at the first analysis)."""
    return ThreadpoolController()


@functools.lru_cache(maxsize=ANALYSIS_CACHE_SIZE)
def _analyze_rack_loop(design: RackLoopDesign, v: float) -> RackLoopResult:
    """:func:`analyze_rack_loop` of a checked speed ``v`` [m/s].

    The 3 × 3 exponentials run on one BLAS thread: a pool of one thread per
    core only hands the tiny products back and forth, which on a busy machine
    cost 4–13 ms per exponential instead of 0.04 ms (a single run and a batch
    worker alike; the limit costs about 0.02 ms).
    """
    theta_op = design.operating_steer_rad(v)
    period_s = design.period_samples * design.rack.sample_time_s
    worst: tuple[float, float, float, float, float] | None = None
    with _blas().limit(limits=1, user_api="blas"):
        for theta0 in (0.0, theta_op):
            for c_f in (0.0, 1.0):
                for kappa in SAT_GAINS:
                    rad = spectral_radius(period_map(design, v, theta0, c_f, kappa))
                    sigma = decay_rate_per_s(rad, period_s)
                    if worst is None or sigma < worst[0]:
                        worst = (sigma, rad, theta0, c_f, kappa)
    assert worst is not None
    g, r = design.smc, design.rack
    quantum = (1.0 - r.iir_gamma) * design.resolution_rad / period_s  # (R.7)
    gain = abs(
        g.model_damping_nms_per_rad - g.model_inertia_kgm2 * g.lambda_per_s
        + g.model_friction_nm / g.friction_velocity_rad_s
        - g.switching_gain_nm / g.boundary_layer_rad_s
    )  # fmt: skip
    q_torque = gain * quantum + (
        g.switching_gain_nm / g.boundary_layer_rad_s * g.lambda_per_s * design.resolution_rad / 2.0
    )
    return RackLoopResult(worst[0], worst[1], worst[2], worst[3], worst[4], theta_op, q_torque)


def min_margin_over_speeds(
    design: RackLoopDesign, speed_min_mps: float, speed_max_mps: float, points: int = 9
) -> RackLoopResult:
    """The least-margin :func:`analyze_rack_loop` over a speed range (a segment's) [1/s].

    ``points`` speeds evenly spaced from ``speed_min_mps`` to ``speed_max_mps``
    (one when they are equal).
    """
    lo = in_range("speed_min_mps", speed_min_mps, 0.0, 100.0)
    hi = in_range("speed_max_mps", speed_max_mps, 0.0, 100.0)
    if hi < lo:
        raise ParameterError("speed_max_mps", f"must be >= speed_min_mps ({lo}), got {hi}")
    speeds = [lo] if hi == lo else list(np.linspace(lo, hi, positive_int("points", points, 2)))
    results = [analyze_rack_loop(design, float(v)) for v in speeds]
    return min(results, key=lambda res: res.margin_per_s)


LOG = logging.getLogger("sbw_eval")
"""The project's logger: a configuration the analysis calls unstable is reported on it."""


_RENDERING_SAID: set[str] = set()
"""Controllers whose uncovered rendering (R.9) this process has warned about."""


def rack_loop_verdict(config: SbwConfig, speed_mps: float, what: str = "run") -> RackLoopDesign:
    """The rack loop of ``config``, judged before a run at its first speed.

    Logs a warning when the whole-loop verdict (R.9) is unstable, saying why
    (the rack loop's margin, a rendering the passivity analysis does not
    cover, or both; the run goes ahead, its segments carry
    ``loop_verdict = unstable``), and returns the design for the per-segment
    verdict.  A rack loop that is unstable is said before every run; a
    rendering that is not covered, with a stable rack loop, once per
    controller in a process (every run of it carries the flag all the same).
    """
    design = RackLoopDesign.from_config(config)
    res = analyze_rack_loop(design, min(max(float(speed_mps), 0.0), 100.0))
    whole = judge_loop(design, res)
    if whole.verdict == UNSTABLE:
        # a rendering the analysis does not cover is a property of the controller: said
        # once per controller in a process, not before each of a batch's runs
        rendering_only = res.verdict == STABLE
        if rendering_only and config.controller in _RENDERING_SAID:
            return design
        if rendering_only:
            _RENDERING_SAID.add(config.controller)
        LOG.warning(
            "%s: the loop of this configuration is not certified at %.0f km/h "
            "(rack sensor %.0f Hz, %.3g deg, controller %s: %s): its segments are flagged "
            "loop_verdict = unstable whatever the passivity margins say%s",
            what, 3.6 * speed_mps,
            1.0 / (design.period_samples * design.rack.sample_time_s),
            math.degrees(design.resolution_rad), config.controller, whole.reason,
            "; the parameter update is held at rho = 1" if config.update.hold else "",
        )  # fmt: skip
    return design


def cli_rack_loop(
    period_s: float, resolution_deg: float, speed_kph: float, controller: str = "proposed"
) -> LoopVerdict:
    """The whole-loop verdict (R.9) of the default configuration with a given rack sensor.

    ``sbw-eval passivity``: the rack loop's margin and whether ``controller``'s
    rendering is covered by the passivity analysis.

    Parameters
    ----------
    period_s
        Rack-sensor period [s]: a whole number (1 … 100) of the 1 ms kernel sample.
    resolution_deg
        Rack-sensor resolution [deg], in (0, 10].
    speed_kph
        Speed [km/h], in [0, 250].
    controller
        Built-in controller or plug-in path (whether it adapts ``k̂_r``, whether
        it renders the steering model).

    Raises
    ------
    ParameterError
        On a non-finite, non-positive or off-grid value (the field is named
        by its option).
    """
    from dataclasses import replace

    from sbw_eval.stack.faults import Faults, SensorFault
    from sbw_eval.stack.simulate import SbwConfig

    in_range("--rack-sensor-period-s", period_s, 0.0, 0.1, low_open=True)
    in_range("--rack-resolution-deg", resolution_deg, 0.0, 10.0, low_open=True)
    in_range("--speed-kph", speed_kph, 0.0, 250.0)
    config = SbwConfig(controller=controller)
    t = config.sensor.sample_time_s
    n = round(period_s / t)
    if n < 1 or abs(n * t - period_s) > 1e-9 * max(1.0, period_s):
        raise ParameterError(
            "--rack-sensor-period-s", f"must be a whole number (1 … 100) of {t:g} s, got {period_s}"
        )
    fault = SensorFault(period_samples=n, resolution_rad=math.radians(resolution_deg))
    config = replace(config, faults=Faults(rack_sensor=fault))
    design = RackLoopDesign.from_config(config)
    return judge_loop(design, analyze_rack_loop(design, speed_kph / 3.6))


RHO_SCHEDULE_MAX = 1e4
"""Largest factor (R.8) raises the adaptation design value ``ρ`` by [-]."""


def schedule_rack_gains(config: SbwConfig, speed_min_mps: float) -> SbwConfig:
    """The configuration with its rack gains scheduled on the rack-sensor rate and speed (R.8).

    Parameters
    ----------
    config
        Whole-vehicle configuration (its rack-sensor fault sets ``N``).
    speed_min_mps
        Lowest speed of the run [m/s] (the largest operating steer).

    Returns
    -------
    SbwConfig
        ``config`` itself when ``N = 1`` or the controller does not adapt
        ``k̂_r`` and the loop is already stable; else a copy with
        ``rack.iir_gamma = γ^N`` and ``smc.adaptation_rho`` raised (by at
        most :data:`RHO_SCHEDULE_MAX`) until :func:`analyze_rack_loop` is
        stable at ``speed_min_mps``, when any such ``ρ`` exists.
    """
    from dataclasses import replace

    v = min(max(float(finite("speed_min_mps", speed_min_mps)), 0.0), 100.0)
    n = config.faults.rack_sensor.period_samples
    if n == 1:
        return config
    scheduled = replace(config, rack=replace(config.rack, iir_gamma=config.rack.iir_gamma**n))
    design = RackLoopDesign.from_config(scheduled)
    if not design.adapts or analyze_rack_loop(design, v).verdict == STABLE:
        return scheduled
    rho0 = config.smc.adaptation_rho

    def stable(factor: float) -> bool:
        d = replace(design, smc=replace(design.smc, adaptation_rho=rho0 * factor))
        return analyze_rack_loop(d, v).verdict == STABLE

    hi = 2.0
    while hi < RHO_SCHEDULE_MAX and not stable(hi):
        hi *= 2.0
    if not stable(hi):
        return scheduled  # no ρ mends it: the verdict stays unstable
    lo = hi / 2.0
    for _ in range(8):  # bisection to 0.3 % of the factor
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if stable(mid) else (mid, hi)
    factor = 1.25 * hi  # a quarter more than the limit: margin for θ beyond θ_op's instant
    return replace(scheduled, smc=replace(scheduled.smc, adaptation_rho=rho0 * factor))
