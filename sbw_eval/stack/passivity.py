"""Passivity analysis of the haptic rendering, chapter 5, and the γ choice of 6.2.

The rendering model (5.5) ``T_mot = B_m ω_IIR + F_m sat(k_f ω_IIR) + K_m θ_sen``
on the plant (2.2) with a quantized, sampled angle sensor is passive when
(5.33a) and the corrected (5.35) hold:

* (5.33a)  ``B_s − (T/2) K_m ≥ 0``
* (5.34a)  ``F_s − K_m Δ/2 − (B_m + F_m k_f)(E_F(γ) + (1−γ)Δ/T) ≥ 0``
* (5.34b)  ``F_s − F_m − K_m Δ/2 − B_m (E_F(γ) + (1−γ)Δ/T) ≥ 0``
* (5.35)   ``max(5.34a, 5.34b) ≥ 0`` — the text prints ``min``; that is a typo
  (only one of the two needs to hold, and with ``min`` the text's own stable
  case 7.1 would be non-passive).

Every margin is returned signed, in N·m·s/rad for (5.33a) and N·m for the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sbw_eval.errors import ParameterError
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams, velocity_estimate_response
from sbw_eval.stack.steering_model import RenderingCoefficients
from sbw_eval.validation import finite, in_range, non_negative, positive

GAMMA_SET = tuple(n / 100.0 for n in range(85, 96))
"""Candidate IIR coefficients of the update algorithm, (6.6)."""
EFFECTIVE_DAMPING_HZ = (0.2, 0.5, 1.0, 2.0)
"""Frequencies of the effective-damping sum, (6.5) [Hz]."""


@dataclass(frozen=True, kw_only=True)
class MotionBounds:
    """Bounds on admissible hand-wheel motion for the worst case ``E_F`` (5.28).

    Attributes
    ----------
    max_rate_rad_s
        Largest hand-wheel speed [rad/s], > 0 or ``inf``; default 20 rad/s
        (≈ 1,150 deg/s, a fast evasive flick).
    max_accel_rad_s2
        Largest hand-wheel acceleration [rad/s²] sustained in the motion
        behind the worst case; default 10 rad/s² (a steering reversal of the
        road-feel band: ±1 rad at 0.5 Hz peaks at 10 rad/s²).

    Notes
    -----
    Wider bounds give a stricter passivity condition.  The defaults are
    chosen so that the *maximum passive damping* against γ (the damping
    ``B_m`` at which (5.35) is just met, :func:`max_passive_damping`) has an
    interior maximum in the (6.6) set, as Fig. 6.1 of the text shows: with
    the Table 2 plant and sensor it peaks at γ = 0.92, beside Table 2's
    γ = 0.93.  ``E_F`` grows with γ while the quantization term
    ``(1−γ)Δ/T`` falls; with 15 rad/s and 50 rad/s² the growth wins from the
    start and the maximum moves to 0.83, outside (6.6), so the criterion
    would always pick its edge.  The verdicts of the five cases of 7.1 are
    the same with either set (a test checks both).
    """

    max_rate_rad_s: float = 20.0
    max_accel_rad_s2: float = 10.0

    def __post_init__(self) -> None:
        if not (isinstance(self.max_rate_rad_s, float) and math.isinf(self.max_rate_rad_s)):
            positive("max_rate_rad_s", self.max_rate_rad_s)  # inf allowed: no rate bound
        positive("max_accel_rad_s2", self.max_accel_rad_s2)


def worst_case_angle_change(
    lag_s: np.ndarray, max_rate_rad_s: float, max_accel_rad_s2: float
) -> np.ndarray:
    """Largest ``θ(hT) − θ(hT − τ)`` [rad] reachable with the bounds.

    The wheel must reverse right after ``hT`` (the worst case of 5.27: motion
    before ``hT`` opposes motion after it), so its velocity at ``hT`` is zero
    and, going back in time, can grow at most at ``max_accel`` up to
    ``max_rate``.  Every lag's angle change is maximised by the same motion,
    so this also maximises the weighted sum (5.28).
    """
    tau = np.asarray(lag_s, dtype=np.float64)
    if math.isinf(max_rate_rad_s):
        return 0.5 * max_accel_rad_s2 * tau**2
    t_sat = max_rate_rad_s / max_accel_rad_s2
    return np.where(
        tau <= t_sat,
        0.5 * max_accel_rad_s2 * tau**2,
        max_rate_rad_s * tau - 0.5 * max_rate_rad_s * t_sat,
    )


@lru_cache(maxsize=4096)
def filter_energy_term(
    gamma: float, sample_time_s: float = 1e-3, bounds: MotionBounds | None = None
) -> float:
    """Worst-case filter energy term ``E_F(γ)`` (5.28) [rad/s].

    Parameters
    ----------
    gamma
        IIR coefficient [-], in [0, 1).
    sample_time_s
        Sampling period ``T`` [s].
    bounds
        Admissible hand-wheel motion; defaults to :class:`MotionBounds`.

    Returns
    -------
    float
        ``(1−γ)² Σ_{n≥1} γ^{n−1} (θ(hT) − θ((h−n)T)) / T`` for the worst
        admissible motion, summed numerically until the neglected tail is
        below ``1e-14`` of the total.

    Notes
    -----
    Grows with γ.  With an acceleration bound alone it has the closed form
    ``α T (1+γ) / (2(1−γ))``, which diverges as γ → 1; a finite rate bound
    caps it at ``max_rate`` (the limit of the weights ``(1−γ)² n γ^{n−1}``).
    """
    g = in_range("gamma", gamma, 0.0, 1.0, high_open=True)
    t = positive("sample_time_s", sample_time_s)
    b = bounds if bounds is not None else MotionBounds()
    if g == 0.0:
        n_max = 1
    else:
        # the tail beyond N is about N² γ^N (1−γ)² / 2 of the total: make it < 1e-14
        n_max = 10
        for _ in range(5):
            n_max = math.ceil(math.log(1e-14 / (n_max**2 * (1.0 - g) ** 2)) / math.log(g))
        n_max = int(min(5e7, max(n_max, 10)))
    total = 0.0
    chunk = 1_000_000
    for start in range(1, n_max + 1, chunk):
        n = np.arange(start, min(n_max, start + chunk - 1) + 1, dtype=np.float64)
        dtheta = worst_case_angle_change(n * t, b.max_rate_rad_s, b.max_accel_rad_s2)
        total += float(np.sum(g ** (n - 1) * dtheta / t))
    return (1.0 - g) ** 2 * total  # (5.28)


@dataclass(frozen=True)
class PassivityResult:
    """Signed margins of the passivity conditions and the verdict.

    Attributes
    ----------
    margin_5_33a
        ``B_s − T K_m / 2`` [N·m·s/rad].
    margin_5_34a, margin_5_34b
        Left-hand sides of (5.34a), (5.34b) [N·m].
    margin_5_35
        ``max(5.34a, 5.34b)`` [N·m] (corrected 5.35).
    e_f
        ``E_F(γ)`` [rad/s].
    passive
        Both (5.33a) and (5.35) hold.
    """

    margin_5_33a: float
    margin_5_34a: float
    margin_5_34b: float
    margin_5_35: float
    e_f: float
    passive: bool

    @property
    def verdict(self) -> str:
        """``passive``, ``fails 5.33a``, ``fails 5.35`` or ``fails 5.33a and 5.35``."""
        if self.passive:
            return "passive"
        failed = [n for n, m in (("5.33a", self.margin_5_33a), ("5.35", self.margin_5_35)) if m < 0]
        return "fails " + " and ".join(failed)

    def to_dict(self) -> dict[str, float | bool | str]:
        """The JSON contract of ``sbw-eval passivity --json`` (plus ``verdict``)."""
        return {
            "passive": self.passive,
            "margin_5_33a": self.margin_5_33a,
            "margin_5_34a": self.margin_5_34a,
            "margin_5_34b": self.margin_5_34b,
            "margin_5_35": self.margin_5_35,
            "e_f": self.e_f,
            "verdict": self.verdict,
        }


def check_coefficients(coeffs: RenderingCoefficients) -> None:
    """Validate rendering coefficients: all finite and ≥ 0."""
    for name in ("b_m", "f_m", "k_f", "k_m"):
        non_negative(name, getattr(coeffs, name))


def _setting(
    gamma: float,
    plant: HandWheelParams | None,
    sensor: SensorParams | None,
    bounds: MotionBounds | None,
) -> tuple[HandWheelParams, SensorParams, float, float]:
    """Plant and sensor (Table 2 defaults), ``E_F(γ)`` and the factor of (5.34a/b) [rad/s].

    The factor is ``E_F(γ) + (1 − γ) Δ_s / T``, which multiplies the damping
    (and, in 5.34a, the friction sensitivity) in both conditions.
    """
    p = plant if plant is not None else HandWheelParams()
    s = sensor if sensor is not None else SensorParams()
    e_f = filter_energy_term(gamma, s.sample_time_s, bounds)
    return p, s, e_f, e_f + (1.0 - gamma) * s.resolution_rad / s.sample_time_s


def analyze(
    coeffs: RenderingCoefficients,
    gamma: float,
    plant: HandWheelParams | None = None,
    sensor: SensorParams | None = None,
    bounds: MotionBounds | None = None,
) -> PassivityResult:
    """Evaluate (5.33a), (5.34a), (5.34b) and the corrected (5.35).

    Parameters
    ----------
    coeffs
        ``B_m, F_m, k_f, K_m`` of the rendering model (5.5).
    gamma
        IIR coefficient [-], in [0, 1).
    plant
        Hand-wheel plant (``B_s``, ``F_s``); Table 2 defaults.
    sensor
        Sensor (``Δ_s``, ``T``); Table 2 defaults.  Its own ``iir_gamma`` is
        ignored in favour of ``gamma``.
    bounds
        Motion bounds for ``E_F``.
    """
    check_coefficients(coeffs)
    p, s, e_f, quant = _setting(gamma, plant, sensor, bounds)
    t, delta = s.sample_time_s, s.resolution_rad
    m33a = p.damping_nms_per_rad - 0.5 * t * coeffs.k_m  # (5.33a)
    m34a = (
        p.friction_nm - 0.5 * coeffs.k_m * delta - (coeffs.b_m + coeffs.f_m * coeffs.k_f) * quant
    )  # (5.34a)
    m34b = p.friction_nm - coeffs.f_m - 0.5 * coeffs.k_m * delta - coeffs.b_m * quant  # (5.34b)
    m35 = max(m34a, m34b)  # (5.35), corrected: max, not min
    return PassivityResult(m33a, m34a, m34b, m35, e_f, bool(m33a >= 0.0 and m35 >= 0.0))


def effective_damping(
    b_m: float,
    gamma: float,
    sample_time_s: float = 1e-3,
    freqs_hz: tuple[float, ...] = EFFECTIVE_DAMPING_HZ,
) -> float:
    """Effective damping (6.5): ``Σ_f Re⁺{B_m D(j2πf)}`` [N·m·s/rad].

    ``D`` is the response of the sampled FD + IIR velocity estimate relative
    to the true velocity (:func:`sbw_eval.stack.sensors.velocity_estimate_response`);
    ``Re⁺`` keeps the positive part.
    """
    non_negative("b_m", b_m)
    return b_m * _effective_damping_factor(float(gamma), float(sample_time_s), tuple(freqs_hz))


@lru_cache(maxsize=4096)
def _effective_damping_factor(
    gamma: float, sample_time_s: float, freqs_hz: tuple[float, ...]
) -> float:
    """``Σ_f max(0, Re D(j2πf))``: (6.5) per unit ``B_m ≥ 0``, cached per γ."""
    d = velocity_estimate_response(np.asarray(freqs_hz), gamma, sample_time_s)
    return float(np.sum(np.maximum(0.0, np.real(d))))


@dataclass(frozen=True)
class GammaChoice:
    """Result of the γ selection of the update algorithm (6.5, 6.6).

    Attributes
    ----------
    gamma
        Chosen IIR coefficient [-].
    scale
        Factor applied to all rendered coefficients, 1 unless no γ was passive.
    effective_damping
        (6.5) at the chosen γ with the scaled ``B_m`` [N·m·s/rad].
    result
        Passivity of the scaled coefficients at the chosen γ.
    reduced
        Whether the coefficients had to be reduced (the logged event).
    """

    gamma: float
    scale: float
    effective_damping: float
    result: PassivityResult
    reduced: bool


def max_passive_scale(
    coeffs: RenderingCoefficients,
    gamma: float,
    plant: HandWheelParams | None = None,
    sensor: SensorParams | None = None,
    bounds: MotionBounds | None = None,
) -> float:
    """Largest factor ``s`` for which ``s·(B_m, F_m, K_m)`` is passive at ``gamma``.

    Every margin is affine and non-increasing in ``s`` (``k_f`` is a
    sensitivity, not scaled), so the bound is the minimum of the (5.33a)
    limit and the larger of the (5.34a), (5.34b) limits.
    """
    p, s, _, quant = _setting(gamma, plant, sensor, bounds)
    t, delta = s.sample_time_s, s.resolution_rad
    fs = p.friction_nm

    def limit(load: float, budget: float) -> float:
        return math.inf if load <= 0 else budget / load

    s33 = limit(0.5 * t * coeffs.k_m, p.damping_nms_per_rad)
    s34a = limit(0.5 * coeffs.k_m * delta + (coeffs.b_m + coeffs.f_m * coeffs.k_f) * quant, fs)
    s34b = limit(coeffs.f_m + 0.5 * coeffs.k_m * delta + coeffs.b_m * quant, fs)
    return min(s33, max(s34a, s34b))


def max_passive_damping(
    coeffs: RenderingCoefficients,
    gamma: float,
    plant: HandWheelParams | None = None,
    sensor: SensorParams | None = None,
    bounds: MotionBounds | None = None,
) -> float:
    """Largest damping ``B_m`` [N·m·s/rad] passive at ``gamma`` with ``F_m, k_f, K_m`` kept.

    Both (5.34a) and (5.34b) fall linearly in ``B_m``; (5.35) holds up to the
    larger of their roots.  Returns ``-inf`` when (5.33a) fails (no damping
    makes the rendering passive) and a negative value when the friction and
    stiffness alone already violate (5.35).  Fig. 6.1 of the text plots this
    against γ.
    """
    check_coefficients(coeffs)
    p, s, _, quant = _setting(gamma, plant, sensor, bounds)
    t, delta = s.sample_time_s, s.resolution_rad
    if p.damping_nms_per_rad - 0.5 * t * coeffs.k_m < 0.0:  # (5.33a)
        return -math.inf
    budget = p.friction_nm - 0.5 * coeffs.k_m * delta
    b_a = budget / quant - coeffs.f_m * coeffs.k_f  # root of (5.34a) in B_m
    b_b = (budget - coeffs.f_m) / quant  # root of (5.34b) in B_m
    return max(b_a, b_b)  # (5.35), corrected


GAMMA_RULES = ("capacity", "rendered")
"""γ criteria of the update (6.5): ``capacity`` maximises the effective damping of the
largest passive damping at each γ (Fig. 6.1), ``rendered`` that of the model's own
``B_m`` (the literal (6.5), which always picks the smallest passive γ)."""


def select_gamma(
    coeffs: RenderingCoefficients,
    plant: HandWheelParams | None = None,
    sensor: SensorParams | None = None,
    bounds: MotionBounds | None = None,
    gammas: tuple[float, ...] = GAMMA_SET,
    rule: str = "capacity",
) -> GammaChoice:
    """Choose γ by maximal effective damping subject to passivity (6.5, 6.6).

    Among the candidates at which the rendering is passive, ``rule =
    "capacity"`` (default) takes the γ whose largest passive damping
    (:func:`max_passive_damping`) has the largest effective damping (6.5):
    the filter coefficient that lets the device render the most damping, the
    reading of Fig. 6.1 and of "the damping coefficient and filter
    coefficient must be determined so that the effective damping torque can
    be maximized".  ``rule = "rendered"`` evaluates (6.5) with the model's
    own ``B_m``; the factor ``Σ Re⁺ D`` falls monotonically with γ, so that
    reading always picks the smallest passive γ and the selection is inert.
    Ties go to the smaller γ.

    If no candidate γ is passive, all rendered coefficients are scaled down
    by the largest factor that makes one passive (times 0.999, to stay
    strictly inside), and ``reduced`` is set so the caller can log it.

    Returns
    -------
    GammaChoice
        ``effective_damping`` is (6.5) of the rendered ``B_m`` at the chosen γ.
    """
    check_coefficients(coeffs)
    if not gammas:
        raise ParameterError("gammas", "must hold at least one candidate in [0, 1)")
    if rule not in GAMMA_RULES:
        raise ParameterError("rule", f"must be one of {list(GAMMA_RULES)}, got {rule!r}")
    s = sensor if sensor is not None else SensorParams()
    candidates = []
    for g in gammas:
        finite("gammas", g)
        res = analyze(coeffs, g, plant, s, bounds)
        if res.passive:
            b_score = (
                coeffs.b_m
                if rule == "rendered"
                else max_passive_damping(coeffs, g, plant, s, bounds)
            )
            score = effective_damping(max(b_score, 0.0), g, s.sample_time_s)  # (6.5)
            candidates.append((score, g, res))
    if candidates:
        _, g, res = max(candidates, key=lambda c: (c[0], -c[1]))
        return GammaChoice(g, 1.0, effective_damping(coeffs.b_m, g, s.sample_time_s), res, False)
    scales = [(max_passive_scale(coeffs, g, plant, s, bounds), g) for g in gammas]
    best_scale, g = max(scales, key=lambda c: (c[0], -c[1]))
    factor = 0.999 * min(1.0, best_scale)
    scaled = RenderingCoefficients(
        b_m=coeffs.b_m * factor, f_m=coeffs.f_m * factor, k_f=coeffs.k_f, k_m=coeffs.k_m * factor
    )
    res = analyze(scaled, g, plant, s, bounds)
    return GammaChoice(g, factor, effective_damping(scaled.b_m, g, s.sample_time_s), res, True)
