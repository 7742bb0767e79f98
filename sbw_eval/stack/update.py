"""Passivity-based parameter update, 6.2: ρ's from the road estimate, γ by (6.5, 6.6).

The road estimator gives ``b̂_r, F̂_r, Δ̂_k``; the update turns them into the
ratios of (6.3), ``ρ_d = b̂_r/b̄_r``, ``ρ_f = F̂_r/F̄_r``, ``ρ_k = Δ̂_k``, limited
to ``[ρ_min, 1]`` (a slippery road only lightens the feel; the floor keeps
the weak damping/friction signals sane, SPEC 3.5).  The updated model is
linearised at the origin at 10 km/h (6.4), and γ is chosen from (6.6) among
the passive candidates (5.33a and corrected 5.35) by the largest effective
damping (6.5) of the largest damping each γ admits (Fig. 6.1; the literal
reading with the model's own ``B_m`` is kept as ``gamma_rule = "rendered"``,
see :func:`sbw_eval.stack.passivity.select_gamma`).  If none is passive, all
three ratios are scaled down by the largest factor that makes one passive
(×0.999) and the event is flagged.
Below 10 km/h nothing is updated: the last applied set is held.

**A passive update (U.1)–(U.6).**  A stiffness ratio that rises while the
rendered spring is deflected adds energy (``½ Δk θ²`` for a linear spring): the
rendering is time varying, which the fixed-parameter margins (5.33a), (5.35)
do not cover.  Every ρ_k change is therefore paid from an energy tank that the
rendered damping and friction fill and whose capacity is a small fraction of
the largest energy the rendered spring has held (:func:`spring_potential`,
:func:`tank_after_sample`, :func:`passive_stiffness_target`,
:func:`tank_after_update`; docs/rack-loop.md, "A passive update").  A rise the
tank cannot pay is limited to what it can, the rest deferred to later updates
(the next time the spring is near rest it costs almost nothing); a fall refills
it.  ρ_d and ρ_f scale memoryless torques and store nothing: they are not
charged.

**No update without information.**  The kernel also holds the ρ's and γ while
the estimator's online excitation is below its threshold
(:func:`sbw_eval.stack.estimator.excitation_step`, the estimator's gate): a
straight road keeps the rendering of the last excited stretch.  With
``UpdateParams.hold`` (a rack loop judged unstable before the run,
:mod:`sbw_eval.stack.rack_loop`) the update never runs: ρ = 1 and its γ for the
whole run.

:func:`update_step` is the compiled per-sample form used by the kernel; it
reproduces :func:`sbw_eval.stack.passivity.select_gamma` (the reference) on
precomputed ``E_F(γ)`` and effective-damping factors, which
:func:`gamma_tables` builds once per sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbw_eval.errors import ParameterError
from sbw_eval.stack.jit import njit
from sbw_eval.stack.passivity import (
    GAMMA_RULES,
    GAMMA_SET,
    MotionBounds,
    effective_damping,
    filter_energy_term,
    select_gamma,
)
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import (
    N_STIFF,
    RAD2DEG,
    RenderingCoefficients,
    damping_torque_sum,
    friction_torque,
)
from sbw_eval.validation import in_range, positive

UPDATE_MIN_SPEED_KPH = 10.0
"""No update below this speed [km/h] (6.2)."""
TANK_FRACTION = 1e-5
"""Default capacity of the update's energy tank, as a fraction of the largest energy
the rendered spring has held at an update [-] (U.5)."""


@dataclass(frozen=True, kw_only=True)
class UpdateParams:
    """Settings of the parameter update.

    Attributes
    ----------
    rho_floor
        Lower limit of every ρ [-], in (0, 1].
    nominal_damping_nms_per_rad
        ``b̄_r``: rack damping of the nominal road [N·m·s/rad], > 0.
    nominal_friction_nm
        ``F̄_r``: rack friction of the nominal road [N·m], > 0.
    min_speed_kph
        Speed below which the update holds [km/h].
    period_s
        Time between two updates [s]: the road estimate moves on a scale of
        seconds, so 100 Hz is ample; the estimator itself runs every sample.
    gamma_rule
        γ criterion (:data:`sbw_eval.stack.passivity.GAMMA_RULES`):
        ``capacity`` (default, Fig. 6.1) or ``rendered`` (the literal (6.5)).
    hold
        Hold the update for the whole run at its initial design (ρ = 1 and
        the γ (6.6) picks for it, the nominal road's passive rendering) [bool].
        Set by the scenario adapters for a configuration whose rack loop the
        analysis calls unstable (``scenarios.adapters``): the road estimate
        of a rack that does not follow its command is not carried into the
        feel.
    tank_fraction
        ``ε``: capacity of the energy tank that pays the ρ_k changes, as a
        fraction of the largest energy the rendered spring has held at an
        update [-], in [0, 1] (U.5).  It bounds the energy the update can
        release over any interval; 0 allows a rise of ρ_k only with the
        spring at rest.
    """

    rho_floor: float = 0.3
    nominal_damping_nms_per_rad: float = 0.3
    nominal_friction_nm: float = 2.0
    min_speed_kph: float = UPDATE_MIN_SPEED_KPH
    period_s: float = 0.01
    gamma_rule: str = "capacity"
    hold: bool = False
    tank_fraction: float = TANK_FRACTION

    def __post_init__(self) -> None:
        if not isinstance(self.hold, bool):
            raise ParameterError("hold", f"must be True or False, got {self.hold!r}")
        if self.gamma_rule not in GAMMA_RULES:
            raise ParameterError(
                "gamma_rule", f"must be one of {list(GAMMA_RULES)}, got {self.gamma_rule!r}"
            )
        in_range("rho_floor", self.rho_floor, 0.0, 1.0, low_open=True)
        positive("nominal_damping_nms_per_rad", self.nominal_damping_nms_per_rad)
        positive("nominal_friction_nm", self.nominal_friction_nm)
        in_range("min_speed_kph", self.min_speed_kph, 0.0, 250.0)
        in_range("period_s", self.period_s, 1e-4, 1.0)
        in_range("tank_fraction", self.tank_fraction, 0.0, 1.0)


def gamma_tables(
    sensor: SensorParams, bounds: MotionBounds | None = None, gammas: tuple[float, ...] = GAMMA_SET
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-γ constants of the update: ``γ``, ``E_F(γ)`` and ``Σ_f Re⁺ D(γ, f)``.

    The effective damping (6.5) of a rendering with ``B_m ≥ 0`` is
    ``B_m · Σ_f max(0, Re D(j2πf))``, so one factor per γ serves every ``B_m``.
    """
    g = np.asarray(gammas, dtype=np.float64)
    ef = np.array([filter_energy_term(float(x), sensor.sample_time_s, bounds) for x in g])
    effd = np.array([effective_damping(1.0, float(x), sensor.sample_time_s) for x in g])  # (6.5)
    return g, ef, effd


@njit
def _margins(
    b_m: float, f_m: float, k_f: float, k_m: float, gamma: float, ef: float,
    b_s: float, f_s: float, delta: float, t_s: float,
) -> tuple[float, float]:  # fmt: skip
    quant = ef + (1.0 - gamma) * delta / t_s
    m33a = b_s - 0.5 * t_s * k_m  # (5.33a)
    m34a = f_s - 0.5 * k_m * delta - (b_m + f_m * k_f) * quant  # (5.34a)
    m34b = f_s - f_m - 0.5 * k_m * delta - b_m * quant  # (5.34b)
    return m33a, max(m34a, m34b)  # (5.35) corrected


@njit
def _max_damping(
    f_m: float, k_f: float, k_m: float, gamma: float, ef: float,
    f_s: float, delta: float, t_s: float,
) -> float:  # fmt: skip
    """Largest passive ``B_m`` at one γ, (5.35) (as :func:`max_passive_damping`, (5.33a) aside)."""
    quant = ef + (1.0 - gamma) * delta / t_s
    budget = f_s - 0.5 * k_m * delta
    return max(budget / quant - f_m * k_f, (budget - f_m) / quant)  # (5.34a), (5.34b) roots


RULE_CAPACITY, RULE_RENDERED = 0, 1
"""Compiled codes of :data:`sbw_eval.stack.passivity.GAMMA_RULES`."""


@njit
def update_step(
    rho_raw: np.ndarray,
    base: np.ndarray,
    plant_sensor: np.ndarray,
    gammas: np.ndarray,
    ef: np.ndarray,
    effd: np.ndarray,
    out: np.ndarray,
    rule: int = RULE_CAPACITY,
) -> None:
    """Choose γ and the applied ρ's for one set of raw ratios.

    Parameters
    ----------
    rho_raw
        ``(ρ_d, ρ_f, ρ_k)`` after limiting to ``[ρ_min, 1]``.
    base
        ``(B_m, F_m, k_f, K_m)`` of the nominal model linearised at 10 km/h (6.4).
    plant_sensor
        ``(B_s, F_s, Δ_s, T)``.
    gammas, ef, effd
        Candidate γ, ``E_F(γ)`` and effective-damping factors (:func:`gamma_tables`).
    out
        Written in place: ``[ρ_d, ρ_f, ρ_k, γ, margin_5_33a, margin_5_35, reduced]``.
    rule
        :data:`RULE_CAPACITY` (score: effective damping of the largest
        passive ``B_m`` at each γ) or :data:`RULE_RENDERED` (of the model's
        ``B_m``), as :func:`sbw_eval.stack.passivity.select_gamma`.
    """
    b_s, f_s, delta, t_s = plant_sensor[0], plant_sensor[1], plant_sensor[2], plant_sensor[3]
    b_m = rho_raw[0] * base[0]  # (6.4)
    f_m = rho_raw[1] * base[1]  # (6.4)
    k_f = base[2]
    k_m = rho_raw[2] * base[3]  # (6.4)
    best = -1
    best_eff = -1.0
    for j in range(gammas.shape[0]):
        m33a, m35 = _margins(b_m, f_m, k_f, k_m, gammas[j], ef[j], b_s, f_s, delta, t_s)
        if m33a >= 0.0 and m35 >= 0.0:
            b_score = b_m
            if rule == RULE_CAPACITY:
                b_score = _max_damping(f_m, k_f, k_m, gammas[j], ef[j], f_s, delta, t_s)
            eff = max(b_score, 0.0) * effd[j]  # (6.5)
            if eff > best_eff:
                best_eff = eff
                best = j
    scale = 1.0
    reduced = 0.0
    if best < 0:
        # largest factor that makes some γ passive (every margin is affine in the factor)
        best_scale = -1.0
        for j in range(gammas.shape[0]):
            quant = ef[j] + (1.0 - gammas[j]) * delta / t_s
            s33 = np.inf if k_m <= 0 else b_s / (0.5 * t_s * k_m)
            la = 0.5 * k_m * delta + (b_m + f_m * k_f) * quant
            lb = f_m + 0.5 * k_m * delta + b_m * quant
            s34a = np.inf if la <= 0 else f_s / la
            s34b = np.inf if lb <= 0 else f_s / lb
            sj = min(s33, max(s34a, s34b))
            if sj > best_scale:
                best_scale = sj
                best = j
        scale = 0.999 * min(1.0, best_scale)
        reduced = 1.0
    g = gammas[best]
    m33a, m35 = _margins(
        scale * b_m, scale * f_m, k_f, scale * k_m, g, ef[best], b_s, f_s, delta, t_s
    )
    out[0] = scale * rho_raw[0]
    out[1] = scale * rho_raw[1]
    out[2] = scale * rho_raw[2]
    out[3] = g
    out[4] = m33a
    out[5] = m35
    out[6] = reduced


@njit
def fixed_update(
    rho: np.ndarray,
    gamma: float,
    base: np.ndarray,
    plant_sensor: np.ndarray,
    gammas: np.ndarray,
    ef: np.ndarray,
    out: np.ndarray,
) -> None:
    """Margins of a fixed design ``(ρ, γ)`` on a given sensor, no choice made.

    The fixed-parameter controllers keep the ρ's and γ of their design
    (for the nominal sensor); this evaluates (5.33a) and (5.35) for them on
    the sensor actually fitted (a degraded one: :mod:`sbw_eval.stack.faults`).

    Parameters
    ----------
    rho
        Applied ``(ρ_d, ρ_f, ρ_k)``.
    gamma
        Applied IIR coefficient [-]; ``E_F`` is taken at the nearest entry of ``gammas``.
    base, plant_sensor, gammas, ef
        As for :func:`update_step` (tables of the fitted sensor).
    out
        Written in place like :func:`update_step`, with ``reduced = 0``.
    """
    j_best = 0
    for j in range(gammas.shape[0]):
        if abs(gammas[j] - gamma) < abs(gammas[j_best] - gamma):
            j_best = j
    m33a, m35 = _margins(
        rho[0] * base[0], rho[1] * base[1], base[2], rho[2] * base[3], gamma, ef[j_best],
        plant_sensor[0], plant_sensor[1], plant_sensor[2], plant_sensor[3],
    )  # fmt: skip
    out[0], out[1], out[2] = rho[0], rho[1], rho[2]
    out[3] = gamma
    out[4] = m33a
    out[5] = m35
    out[6] = 0.0


@njit
def limited_ratios(
    damping_hat: float, friction_hat: float, ratio_hat: float,
    nominal_damping: float, nominal_friction: float, floor: float, out: np.ndarray,
) -> None:  # fmt: skip
    """Raw ratios (6.3) limited to ``[floor, 1]``, written to ``out``."""
    out[0] = min(1.0, max(floor, damping_hat / nominal_damping))  # (6.3) ρ_d
    out[1] = min(1.0, max(floor, friction_hat / nominal_friction))  # (6.3) ρ_f
    out[2] = min(1.0, max(floor, ratio_hat))  # (6.3) ρ_k


DEG2RAD = 1.0 / RAD2DEG
"""Radians per degree [rad/deg]."""


@njit
def spring_potential(theta: float, theta0: float, a: np.ndarray) -> float:
    """Energy stored in the rendered stiffness (3.2)/(3.11) at ρ_k = 1, (U.1) [J].

    ``V(θ) = ∫ T_s dθ = (π/180) [½ a_20 (x − x_0)² + Σ_{i<20} a_i F_i(x)]`` with
    ``x = θ`` in degrees and ``F_i(x) = ∫_0^|x| f_i = ((|x|+1)^{q_i} − 1)/q_i − |x|``,
    ``q_i = (i + 60)/40`` (the antiderivative of the basis (3.3)).  ``V ≥ 0`` for
    non-negative coefficients (every shipped table), 0 at the equilibrium.

    Parameters
    ----------
    theta, theta0
        Angle the spring is rendered at (``θ_sen``) and the elastic equilibrium
        felt (3.10) [rad].
    a
        Stiffness coefficients at the current speed (3.6).
    """
    x = theta * RAD2DEG
    d = x - theta0 * RAD2DEG
    total = 0.5 * a[N_STIFF - 1] * d * d  # (3.11) linear part
    ax = abs(x)
    if ax > 0.0:
        log_ax1 = np.log1p(ax)
        for i in range(1, N_STIFF):
            q = (i + 60) / 40.0
            total += a[i - 1] * (np.expm1(q * log_ax1) / q - ax)  # ∫ f_i, (3.3)
    return total * DEG2RAD  # (U.1)


@njit
def fill_is_nonnegative(b: np.ndarray) -> bool:
    """Whether the tank's fill (U.3) is ≥ 0 at every rate: every damping coefficient ≥ 0.

    Each basis term ``u^(i+20) − 1`` (3.3) is ≥ 0 and takes the sign of the rate,
    as does the friction's ``sat`` (3.4), so with ``b ≥ 0`` (and ρ ≥ 0) the fill
    ``T ω (ρ_d T_d(ω) + ρ_f T_f(ω))`` is ≥ 0: a full tank stays full exactly
    (``min(E_max, E_max + fill) = E_max``), and the kernel skips its sample.
    """
    for i in range(b.shape[0]):
        if not b[i] >= 0.0:
            return False
    return True


@njit
def tank_after_sample(
    tank: float, w_iir: float, rho_d: float, rho_f: float, b: np.ndarray, b_sum: float,
    f_sen_per_dps: float, t_s: float, capacity: float,
) -> float:  # fmt: skip
    """The tank after one sample: plus the energy the rendered damping and friction took, (U.3) [J].

    ``E_T ← min(E_max, max(0, E_T + T ω_IIR (ρ_d T_f.d(ω_IIR) + ρ_f T_f.f(ω_IIR))))``:
    the rendering's dissipative torques of (6.2) at the filtered rate over one
    sample ``T`` (for a first-order filter ``∫ ω_IIR² = ∫ ω_IIR ω`` over a
    period, so this is what the port absorbs).  Never negative, never above
    the capacity ``E_max`` (U.5).
    """
    torque = rho_d * damping_torque_sum(w_iir, b, b_sum) + rho_f * friction_torque(
        w_iir, b, f_sen_per_dps
    )  # (6.2) damping and friction
    return min(capacity, max(0.0, tank + t_s * w_iir * torque))  # (U.3)


@njit
def passive_stiffness_target(rho_k: float, target: float, potential: float, tank: float) -> float:
    """The ρ_k an update may apply towards ``target`` with the tank it has, (U.4).

    A change injects ``(ρ_k⁺ − ρ_k) V(θ_sen)`` (U.2); one the tank cannot pay is
    limited to ``ρ_k + E_T / V`` (the rest waits for a later update).  A change
    that takes energy out of the spring (a fall with ``V > 0``) is never limited.
    """
    injected = (target - rho_k) * potential  # (U.2)
    if injected <= tank:
        return target
    limited = rho_k + tank / potential  # (U.4): injected > tank ≥ 0, so potential ≠ 0
    while (limited - rho_k) * potential > tank:  # rounded towards ρ_k: the tank pays exactly
        limited = np.nextafter(limited, rho_k)
    return limited


@njit
def passive_change(rho_k: float, rho_k_new: float, potential: float, tank: float) -> bool:
    """Whether the tank pays a ρ_k change (U.2): ``(ρ_k⁺ − ρ_k) V ≤ E_T``.

    Always true for a change :func:`passive_stiffness_target` limited and then
    only scaled down (6.6) with ``V ≥ 0``; false (the update deferred, the last
    set held) where the scale-down of a ``V < 0`` spring would inject more.
    """
    return (rho_k_new - rho_k) * potential <= tank


@njit
def tank_after_update(
    tank: float, rho_k: float, rho_k_new: float, potential: float, capacity: float
) -> float:
    """The tank after a ρ_k change from ``rho_k`` to ``rho_k_new`` at ``V`` [J], (U.4).

    Pays the injection (U.2) or, for a change that takes energy out of the
    spring, is refilled by it; kept in ``[0, E_max]``.
    """
    return min(capacity, max(0.0, tank - (rho_k_new - rho_k) * potential))  # (U.4)


def reference_update(
    rho_raw: tuple[float, float, float],
    base: RenderingCoefficients,
    plant: HandWheelParams,
    sensor: SensorParams,
    bounds: MotionBounds | None = None,
    rule: str = "capacity",
) -> tuple[tuple[float, float, float], float, float, float, bool]:
    """The update by the reference analysis (:func:`select_gamma` with ``rule``).

    Returns
    -------
    tuple
        Applied ``(ρ_d, ρ_f, ρ_k)``, γ, margin 5.33a, margin 5.35, reduced.
    """
    coeffs = RenderingCoefficients(
        b_m=rho_raw[0] * base.b_m,
        f_m=rho_raw[1] * base.f_m,
        k_f=base.k_f,
        k_m=rho_raw[2] * base.k_m,
    )
    choice = select_gamma(coeffs, plant, sensor, bounds, rule=rule)
    s = choice.scale
    rho = (s * rho_raw[0], s * rho_raw[1], s * rho_raw[2])
    return rho, choice.gamma, choice.result.margin_5_33a, choice.result.margin_5_35, choice.reduced
