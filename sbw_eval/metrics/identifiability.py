r"""Whether a stretch of a run identifies the stiffness ratio, and its settled truth.

The road estimator (4.9–4.14) regresses the rack load on
``H = [θ̇_r, sgn(θ̇_r), K̄_r(v) θ_r]``; the stiffness ratio ``Δ_k`` is the
coefficient of the last column.  A stretch of road where the rack hardly
steers — a straight with nothing to excite it — carries no information about
``Δ_k``: the estimate there drifts wherever the other columns and the noise
push it, and is not a score.  :func:`segment_truth` decides, from the
noise-free truth signals of the stretch, whether it is *identifiable*, and
fits its *settled* true ratio.

Excitation criterion
--------------------
The information the regression has about ``Δ_k`` is the part of the
``K̄_r θ_r`` column that the damping and friction columns cannot explain: with
``A = HᵀH`` over the stretch, the Schur complement

.. math:: S = A_{33} - A_{3,12} A_{12,12}^{+} A_{12,3},

the least-squares variance of ``Δ`` being ``σ²/S`` for a measurement noise
``σ``.  Here the columns it is taken against are ``[1, θ̇_r, sgn(θ̇_r)]``: a
constant is added to damping and friction because a rack held still (a
steady curve, a wheel come to rest after a release) is held by static
friction anywhere within ``±F_r``, so its steady load does not tell the
stiffness from the stiction; only the rack's *movement* identifies ``Δ``.
Expressed as a rack-steer angle,

.. math:: θ_{exc} = \sqrt{S / n} \,/\, \sqrt{\overline{K̄_r^2}} \quad [rad],

it is the RMS rack-steer movement left once damping, friction and a steady
offset are accounted for (the RMS of ``θ_r`` for a rack weaving about the
centre at constant speed).  A stretch is identifiable when it lasts at least
:data:`MIN_DURATION_S` (one half-cycle of the catalogue's 0.5 Hz weave) and
``θ_exc >= MIN_EXCITATION_RAD`` = 0.01 rad.  Why that threshold:

* it is the windowed truth's own rule
  (:data:`sbw_eval.stack.truth.DEFAULT_MIN_EXCITATION_RAD`): below it the
  harness has no truth either;
* it is 29 quanta of the whole vehicle's 0.02 deg rack sensor and 5.7 of a
  0.1 deg one (the coarse end of rack sensors).  The sensed angle carries a
  rounding error of RMS ``q/√12``; as an error in the regressor it attenuates
  ``Δ̂`` by ``(q²/12)/θ_exc²`` — 0.26 % at the threshold, but 8 % at one
  quantum of excitation and more below, where the sensed column is mostly
  rounding and sign;
* a straight driven hands-on at a few tenths of a degree stays below it,
  while the catalogue's weaves (0.2 rad and more at the hand wheel, rack
  steer in the same coordinates) are well above it.

Settled truth
-------------
The same regression, least squares of the noise-free rack load of the truth
model (:mod:`sbw_eval.stack.truth` defines the load, the dead-band sign and the
rows: a stuck rack adds none, rows and load pass the estimator's pre-filter)
over the **last** :data:`SETTLE_WINDOW_S` of the stretch (the whole stretch
when it is shorter): the value the truth has settled to by the end of the
stretch, taken wholly inside it.  It is one constant per stretch, so a
convergence time measured against it from the stretch's start carries no
window delay; and it is the operating point the estimate at the end of the
stretch is tracking (the true ratio depends on the operating point — a curve
within a wet stretch reads lower than the straight after it — so a fit over
the whole stretch would compare the final estimate with an average of other
operating points).  The final window must itself pass the excitation rule,
or the stretch is not identifiable: its end carries no truth.  Nor is a
stretch whose fitted ratio falls outside the physical range (below, by more
than the band's floor of 0.02): there the estimator's own model does not
describe the rack load — e.g. a rack chattering at 25 km/h, where
``K̄_r`` is 3 N·m/rad and the tyre's lag dominates a load of ±0.9 N·m, fits
a "ratio" of 3.3 — and there is no truth to score an estimate against.

Physical range
--------------
A stiffness ratio ``Δ = K_r / K̄_r`` is positive; the calibration of ``K̄_r``
puts dry asphalt at about 1 where drivers are, a saturating tyre only lowers
it, and light-load operating points raise it by a few percent.  The range
:data:`STIFFNESS_RATIO_RANGE` = [0, 1.5] is the one a reported estimate must
lie in; scorers report no estimate for a stretch that is not identifiable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np
import numpy.typing as npt

from sbw_eval.errors import ParameterError
from sbw_eval.metrics.convergence import ABS_BAND
from sbw_eval.stack.truth import (
    DEFAULT_MIN_EXCITATION_RAD,
    DEFAULT_PREFILTER_HZ,
    DEFAULT_SIGN_DEADBAND_RAD_S,
    DEFAULT_STICK_BAND_RAD_S,
    DEFAULT_WINDOW_S,
    MAX_CONDITION,
    deadband_sign,
    truth_rows,
)
from sbw_eval.validation import finite, non_negative, positive

FloatArray = npt.NDArray[np.float64]

MIN_EXCITATION_RAD: float = DEFAULT_MIN_EXCITATION_RAD
"""Least excitation ``θ_exc`` of an identifiable stretch [rad] (module notes)."""
MIN_DURATION_S = 1.0
"""Shortest identifiable stretch [s]: one half-cycle of a 0.5 Hz weave."""
SETTLE_WINDOW_S: float = DEFAULT_WINDOW_S
"""Final part of a stretch its settled truth is fitted over [s] (the truth window)."""
PREFILTER_LEAD_S = 0.5
"""Time the truth's pre-filter runs before the settle window [s]: its two 5 Hz sections
forget their start to below 1e-4 in 0.4 s (computed: ``(1 + t/τ) e^(−t/τ)``, τ = 32 ms)."""
EXCITATION_CHUNK = 1 << 13
"""Samples per piece in which :func:`excitation_rad` accumulates its regression [-]."""

STIFFNESS_RATIO_RANGE = (0.0, 1.5)
"""Physical range of the stiffness ratio ``Δ_k`` [-] (module notes)."""


@dataclass(frozen=True, kw_only=True)
class SegmentTruth:
    """Identifiability and settled true stiffness ratio of a stretch.

    Attributes
    ----------
    identifiable
        Long enough, excited enough (over the whole stretch and over its
        final window), well conditioned and finite.
    excitation_rad
        ``θ_exc`` of the module notes over the whole stretch [rad]; NaN if
        the data are not finite.
    duration_s
        Length of the stretch [s].
    stiffness_ratio
        Settled true ratio, fitted over the final window [-]; NaN when not
        identifiable.
    """

    identifiable: bool
    excitation_rad: float
    duration_s: float
    stiffness_ratio: float

    def __post_init__(self) -> None:
        if self.identifiable and not math.isfinite(self.stiffness_ratio):
            raise ParameterError("stiffness_ratio", "must be finite for an identifiable stretch")


def _column(field: str, values: Any, n: int | None) -> FloatArray:
    """A 1-D float array (length ``n`` when given), non-finite values allowed."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(field, f"must be a real array ({exc})") from None
    if arr.ndim != 1:
        raise ParameterError(field, f"must be 1-D, got shape {arr.shape}")
    if n is not None and arr.size != n:
        raise ParameterError(field, f"must have the length of rack_load_nm ({n}), got {arr.size}")
    return arr


def excitation_rad(
    theta_r_rad: Any,
    omega_r_rad_s: Any,
    kbar_nm_per_rad: Any,
    *,
    sign_deadband_rad_s: float = DEFAULT_SIGN_DEADBAND_RAD_S,
) -> float:
    """Rack-steer excitation ``θ_exc`` of the stiffness column [rad] (module notes).

    Parameters
    ----------
    theta_r_rad
        Rack-steer angle [rad] (n,).
    omega_r_rad_s
        Rack-steer velocity [rad/s] (n,).
    kbar_nm_per_rad
        Nominal lateral stiffness ``K̄_r(v)`` [N·m/rad] (n,).
    sign_deadband_rad_s
        Dead band of the sign column [rad/s], >= 0.

    Returns
    -------
    float
        ``sqrt(S/n) / sqrt(mean(K̄²))`` with ``S`` against ``[1, ω, sgn ω]``;
        0 for an empty stretch or ``K̄ = 0``; NaN if an input is not finite.

    Notes
    -----
    The regression is accumulated over pieces of :data:`EXCITATION_CHUNK`
    samples: the 3×3 normal equations first, then the residual sum ``S``
    with the solved coefficients, so that an hour-long stretch needs no
    ``n × 3`` matrix.  ``S`` is stationary in the coefficients, so the
    solution's rounding enters it only to second order; against a
    least-squares solve of the whole ``n × 3`` matrix the result agrees to
    about 1e-13 relative (tested), not bit for bit.
    """
    theta = _column("theta_r_rad", theta_r_rad, None)
    n = theta.size
    omega = _column("omega_r_rad_s", omega_r_rad_s, n)
    kbar = _column("kbar_nm_per_rad", kbar_nm_per_rad, n)
    deadband = non_negative("sign_deadband_rad_s", sign_deadband_rad_s)
    if not all(np.all(np.isfinite(x)) for x in (theta, omega, kbar)):
        return math.nan
    if n == 0:
        return 0.0
    pieces = range(0, n, EXCITATION_CHUNK)
    # sums of squares rounded once (math.fsum), not through BLAS, whose kernel varies per CPU
    # (each piece as Python floats: the same values, summed without a numpy scalar per sample)
    k2 = math.fsum(chain.from_iterable(np.square(kbar[a : a + EXCITATION_CHUNK]).tolist()
                                       for a in pieces)) / n  # fmt: skip
    if k2 <= 0.0:
        return 0.0

    def piece(a: int) -> tuple[FloatArray, FloatArray]:  # regressors [1, ω, sgn ω] and K̄θ
        w = slice(a, a + EXCITATION_CHUNK)
        om = omega[w]
        x = np.column_stack([np.ones(om.size), om, deadband_sign(om, deadband)])
        return x, kbar[w] * theta[w]

    gram = np.zeros((3, 3))
    rhs = np.zeros(3)
    for a in pieces:
        x, col = piece(a)
        gram += x.T @ x
        rhs += x.T @ col
    coef, *_ = np.linalg.lstsq(gram, rhs, rcond=None)

    def squares(a: int) -> list[float]:  # squared residuals of one piece
        x, col = piece(a)
        resid = col - x @ coef
        return np.square(resid).tolist()

    rss = math.fsum(chain.from_iterable(squares(a) for a in pieces))  # a piece at a time
    return float(math.sqrt(rss / n / k2))


def segment_truth(
    rack_load_nm: Any,
    theta_r_rad: Any,
    omega_r_rad_s: Any,
    kbar_nm_per_rad: Any,
    *,
    sample_time_s: float,
    min_excitation_rad: float = MIN_EXCITATION_RAD,
    min_duration_s: float = MIN_DURATION_S,
    settle_window_s: float = SETTLE_WINDOW_S,
    sign_deadband_rad_s: float = DEFAULT_SIGN_DEADBAND_RAD_S,
) -> SegmentTruth:
    """Identifiability and settled true stiffness ratio of a stretch (module notes).

    Parameters
    ----------
    rack_load_nm
        Noise-free rack load of the truth model [N·m] (n,), as in
        :func:`sbw_eval.stack.truth.windowed_stiffness_ratio`.
    theta_r_rad
        Rack-steer angle of the truth [rad] (n,).
    omega_r_rad_s
        Rack-steer velocity of the truth [rad/s] (n,).
    kbar_nm_per_rad
        Nominal lateral stiffness ``K̄_r(v)`` [N·m/rad] (n,).
    sample_time_s
        Sample time [s], > 0.
    min_excitation_rad
        Least ``θ_exc`` of an identifiable stretch [rad], >= 0.
    min_duration_s
        Shortest identifiable stretch [s], >= 0.
    settle_window_s
        Final part of the stretch the settled truth is fitted over [s], > 0.
    sign_deadband_rad_s
        Dead band of the sign column [rad/s], >= 0.

    Returns
    -------
    SegmentTruth
        Never raises on a short, quiet or diverged stretch: it is then not
        identifiable.

    Raises
    ------
    ParameterError
        Naming the argument: not 1-D, different lengths, or an option out of
        range.
    """
    load = _column("rack_load_nm", rack_load_nm, None)
    n = load.size
    theta = _column("theta_r_rad", theta_r_rad, n)
    omega = _column("omega_r_rad_s", omega_r_rad_s, n)
    kbar = _column("kbar_nm_per_rad", kbar_nm_per_rad, n)
    dt = positive("sample_time_s", sample_time_s)
    min_exc = non_negative("min_excitation_rad", min_excitation_rad)
    min_dur = non_negative("min_duration_s", finite("min_duration_s", min_duration_s))
    settle = positive("settle_window_s", settle_window_s)
    duration = n * dt
    exc = excitation_rad(theta, omega, kbar, sign_deadband_rad_s=sign_deadband_rad_s)
    no = SegmentTruth(
        identifiable=False, excitation_rad=exc, duration_s=duration, stiffness_ratio=math.nan
    )
    if not np.all(np.isfinite(load)) or not math.isfinite(exc):
        return no
    if duration < min_dur * (1.0 - 1e-9) or exc < min_exc or exc <= 0.0:
        return no
    first = max(0, n - round(settle / dt))
    if first == 0:  # the stretch is no longer than the settle window: its tail is all of it
        tail_exc = exc
    else:
        tail_exc = excitation_rad(
            theta[first:], omega[first:], kbar[first:], sign_deadband_rad_s=sign_deadband_rad_s
        )
    if not tail_exc >= max(min_exc, 1e-300):
        return no
    ratio = _fit_ratio(load, theta, omega, kbar, sign_deadband_rad_s, dt, first)
    low, high = STIFFNESS_RATIO_RANGE
    if not (low - ABS_BAND <= ratio <= high):  # NaN fails too
        return no
    return SegmentTruth(
        identifiable=True, excitation_rad=exc, duration_s=duration, stiffness_ratio=ratio
    )


def _fit_ratio(
    load: FloatArray, theta: FloatArray, omega: FloatArray, kbar: FloatArray, deadband: float,
    sample_time_s: float, first: int,
) -> float:  # fmt: skip
    """Least-squares ``Δ`` of ``[ω, sgn ω, K̄θ]`` against the load from sample ``first`` on.

    The rows of the windowed truth (:func:`sbw_eval.stack.truth.truth_rows`: a stuck
    rack adds none, rows and load through the estimator's pre-filter, started
    :data:`PREFILTER_LEAD_S` before ``first`` where the stretch has it, so that the
    tail's rows carry no start of the filter); NaN if ill-conditioned.
    """
    lead = max(0, first - round(PREFILTER_LEAD_S / sample_time_s))
    h, y, _ = truth_rows(
        omega[lead:], theta[lead:], load[lead:], kbar[lead:], deadband,
        DEFAULT_STICK_BAND_RAD_S, DEFAULT_PREFILTER_HZ, sample_time_s,
    )  # fmt: skip
    h, y = h[first - lead :], y[first - lead :]
    scale = np.sqrt(np.mean(h * h, axis=0))
    keep = scale > 0.0  # a column that vanishes (e.g. no sign change) carries nothing
    hs = h[:, keep] / scale[keep]
    a = hs.T @ hs
    d = np.sqrt(np.diag(a))
    if not keep[2] or np.linalg.cond(a / np.outer(d, d)) > MAX_CONDITION:
        return math.nan
    coef, *_ = np.linalg.lstsq(hs, y, rcond=None)
    return float(coef[-1] / scale[2])
