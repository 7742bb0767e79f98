r"""Ground-truth stiffness ratio for scoring the road estimator (SPEC §3.5).

On a slippery road a tyre's cornering stiffness hardly changes; what changes is
how early the lateral force and, sooner still, the aligning moment saturate.
The "true" stiffness ratio therefore depends on the operating point, and it is
defined **the way the estimator sees it**: the least-squares fit of the
estimator's regressors (:func:`sbw_eval.stack.estimator.regression`, without
the inertia column) to the **noise-free** rack load of the truth model over a
trailing (causal) window,

.. math:: \tau_r[j] \approx b\,\omega_r[j] + F\,\operatorname{sgn}(\omega_r[j])
          + \Delta\,\bar K_r(v[j])\,\theta_r[j],\qquad
          t_k - T_w < t_j \le t_k

so that ``Δ[k]`` is the stiffness ratio the estimator ought to converge to at
sample ``k``.  The ``K̄_r(v)`` column already carries the nominal stiffness, so
the fitted coefficient is the ratio ``Δ = K_r / K̄_r`` (4.10) directly.

With a load model that carries the vehicle's dynamics (the default car's does,
:class:`~sbw_eval.stack.lateral_load.LateralLoadModel`), the estimator's stiffness
column is ``K̄_r(v) θ_d`` with the dynamic rack steer ``θ_d``
(:func:`~sbw_eval.stack.lateral_load.dynamic_steer_step`), and the truth is fitted
to the same column: pass ``θ_d`` of the **true** rack steer as ``theta_r_rad`` (the
kernel's output ``rack_steer_dynamic_rad``), so that ``Δ`` reads the road and not
the weave's frequency.

Everything is in rack-steer coordinates (SPEC §2): angle ``θ_r`` [rad],
velocity ``ω_r`` [rad/s], load torque [N·m], ``K̄_r`` [N·m/rad].

Decisions:

* **Load.**  ``rack_load_nm`` is the load the regression explains: the truth
  model's tyre load on the rack plus, if wanted, the rack's own damping and
  friction, with the inertia term ``M_r θ̈_r`` already removed (the estimator
  subtracts the known inertia term from ``Y`` by default).  No noise.
* **Sign.**  ``sgn(ω_r)`` is the estimator's dead-band sign: ``+1`` above
  ``sign_deadband_rad_s``, ``−1`` below its negative, ``0`` in between, so a
  rack at rest does not read as sliding.  Pass the noise-free truth velocity;
  pass the IIR-filtered velocity instead to reproduce the estimator's
  regressors exactly (its phase lag then lands in ``b`` as it does in ``b̂``).
* **A stuck rack reads nothing (4.12s).**  A sample whose true rack-steer
  velocity is inside the estimator's stick band, ``|ω_r| <
  stick_band_rad_s``, adds no row to the fit, as it adds none to the
  estimator's: while the rack sticks at a reversal its static friction takes
  whatever value balances the motor against the tyre, so the rack's force
  balance says nothing about the load there.  Those instants are the
  steering's peaks, where a tyre near its limit is most nonlinear, so the
  fitted ratio depends on whether they count: on snow at 80 km/h and
  0.15 Hz, where the rack sticks for 16 % of the weave, a fit over every
  sample reads 0.667 and the fit over the samples the rack's balance can
  see 0.703.  The truth is the second (``stick_band_rad_s = 0`` gives the
  first).  The excitation test below still takes every sample.
* **In the load model's band, through the estimator's pre-filter.**  Every
  column and the load pass the estimator's measurement pre-filter
  (:func:`sbw_eval.stack.estimator.prefilter_into`: two first-order sections
  at ``prefilter_hz``, from rest, the zero rows of the stuck samples
  included) before the sums, as the estimator's rows do.  The load model
  is one of the weave's band (0.1–1.2 Hz); what the rack does far above it
  is not the road's stiffness.  A rack loop that chatters shows why: the
  rack-force baseline's rack oscillates at 55 Hz with half of its velocity's
  RMS (snow, 120 km/h, 0.5 Hz), the tyre hardly answers at 55 Hz, and a fit
  of the unfiltered samples spends its damping and friction on that and
  reads 0.713 where the fit in the band reads 0.600.  For the proposed
  controller the two differ by 0.1–3 % (computed on the weave grid's
  failing cells).  ``prefilter_hz = 0`` fits the raw samples.
* **Window.**  Sample ``j`` belongs to the window of sample ``k`` when
  ``t_k − window_s < t_j ≤ t_k`` (causal, ``window_s`` long); every sample has
  weight 1, as in the estimator's per-sample updates.  A window is full once
  ``t_k − window_s ≥ t_0``.  Choose ``window_s`` spanning a whole number of
  half-cycles of the manoeuvre (:func:`half_cycle_window_s`), or the truth
  ripples by 1–2 % (SPEC trap).
* **Vectorised.**  The normal equations ``A = Σ h hᵀ``, ``c = Σ h τ`` of every
  window are differences of cumulative sums (the columns are scaled to unit
  RMS over the whole record first, which keeps the sums well conditioned);
  the stacked ``(n, 3, 3)`` systems are solved by one
  :func:`numpy.linalg.solve`.
* **NaN means "not identifiable here".**  A sample gets NaN before the first
  full window, where the window holds fewer than 3 rows (moving samples), where the RMS of
  ``θ_r`` over the window is below ``min_excitation_rad`` (at a tiny amplitude
  wet and dry are honestly indistinguishable, and the harness says so rather
  than pretend), and where the normal matrix, scaled to unit diagonal, has a
  condition number above :data:`MAX_CONDITION` or a zero diagonal (a column
  that vanishes over the window, e.g. a rack at rest or ``K̄_r = 0`` at
  standstill).  Scorers must skip NaN samples, not treat them as a value.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from sbw_eval.errors import ParameterError
from sbw_eval.stack.estimator import EstimatorParams, prefilter_pole_of, prefilter_rows
from sbw_eval.validation import finite_array, in_range, non_negative, positive

FloatArray = npt.NDArray[np.float64]

DEFAULT_WINDOW_S = 10.0 / 3.0
"""Default truth window [s]: two half-cycles of the 0.3 Hz weave of the studies."""
DEFAULT_MIN_EXCITATION_RAD = 0.01
"""Default RMS rack steer below which the ratio is not identifiable [rad]."""
MAX_CONDITION = 1e6
"""Largest condition number of the unit-diagonal normal matrix still trusted [-]."""

DEFAULT_SIGN_DEADBAND_RAD_S: float = EstimatorParams.sign_deadband_rad_s
"""Sign dead band [rad/s], the estimator's default (``EstimatorParams``)."""
DEFAULT_STICK_BAND_RAD_S: float = EstimatorParams.stick_band_rad_s
"""Stick band [rad/s] below which a sample adds no row (4.12s), the estimator's floor."""
DEFAULT_PREFILTER_HZ: float = EstimatorParams.prefilter_hz
"""Corner of the rows' pre-filter [Hz], the estimator's default."""

N_REGRESSORS = 3
"""Columns of the truth regression ``[ω_r, sgn(ω_r), K̄_r θ_r]``."""


def deadband_sign(omega_rad_s: FloatArray, deadband_rad_s: float) -> FloatArray:
    """Sign of a velocity with a dead band, as in the estimator's regression.

    Parameters
    ----------
    omega_rad_s
        Rack-steer velocity [rad/s].
    deadband_rad_s
        ``|ω|`` at or below which the sign is 0 [rad/s], >= 0.

    Returns
    -------
    numpy.ndarray
        ``+1`` where ``ω > deadband``, ``−1`` where ``ω < −deadband``, else 0.
    """
    w = np.asarray(omega_rad_s, dtype=np.float64)
    return np.where(w > deadband_rad_s, 1.0, np.where(w < -deadband_rad_s, -1.0, 0.0))


def _same_length(field: str, values: Any, n: int) -> FloatArray:
    """Return a finite 1-D float array of length ``n`` or raise naming ``field``."""
    arr = finite_array(field, values, ndim=1)
    if arr.shape[0] != n:
        raise ParameterError(field, f"must have the length of time_s ({n}), got {arr.shape[0]}")
    return arr


def _window_sums(cum: FloatArray, start: npt.NDArray[np.intp]) -> FloatArray:
    """Sums over ``[start[k], k]`` from a prefix sum with a leading zero row."""
    return cum[1:] - cum[start]


def _signals(
    time_s: Any, rack_load_nm: Any, theta_r_rad: Any, omega_r_rad_s: Any, kbar_nm_per_rad: Any
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Validated ``time_s``, its steps, load, angle, rate and ``K̄_r`` per sample."""
    t = finite_array("time_s", time_s, ndim=1)
    m = t.shape[0]
    if m < 2:
        raise ParameterError("time_s", f"need at least 2 samples, got {m}")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        row = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise ParameterError("time_s", f"must be strictly increasing; entry {row} does not advance")
    load = _same_length("rack_load_nm", rack_load_nm, m)
    theta = _same_length("theta_r_rad", theta_r_rad, m)
    omega = _same_length("omega_r_rad_s", omega_r_rad_s, m)
    kbar_in = finite_array("kbar_nm_per_rad", kbar_nm_per_rad)
    if kbar_in.ndim == 0:
        kbar = np.full(m, float(kbar_in))
    else:
        kbar = _same_length("kbar_nm_per_rad", kbar_in, m)
    if np.any(kbar < 0.0):
        row = int(np.flatnonzero(kbar < 0.0)[0])
        raise ParameterError("kbar_nm_per_rad", f"must be >= 0; entry {row} is {kbar[row]}")
    return t, steps, load, theta, omega, kbar


def truth_rows(
    omega: FloatArray, theta: FloatArray, load: FloatArray, kbar: FloatArray,
    deadband: float, stick: float, corner_hz: float, step_s: float,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:  # fmt: skip
    """The truth's rows ``H`` (m, 3), its load (m,) and the moving samples (m,).

    The estimator's regressors without the inertia column (4.12), a zero row
    where the rack is stuck (4.12s), then all of it through the estimator's
    pre-filter at ``corner_hz`` (0: none) from rest (module notes).

    Parameters
    ----------
    omega, theta, load, kbar
        Rack-steer rate [rad/s], the stiffness column's angle [rad], the
        noise-free load [N·m] and ``K̄_r`` [N·m/rad] per sample (m,).
    deadband
        Sign dead band [rad/s].
    stick
        Stick band [rad/s]: a slower sample is a zero row.
    corner_hz
        Pre-filter corner [Hz]; 0: none.
    step_s
        Sample time [s].
    """
    h = np.column_stack([omega, deadband_sign(omega, deadband), kbar * theta])
    moving = np.abs(omega) >= stick  # (4.12s): a stuck rack adds no row
    h[~moving] = 0.0
    y = np.where(moving, load, 0.0)
    if corner_hz > 0.0:  # the estimator's pre-filter, every column and the load alike
        h, y = prefilter_rows(h, y, prefilter_pole_of(corner_hz, step_s))
    return h, y, moving


def windowed_stiffness_ratio(
    time_s: Any,
    rack_load_nm: Any,
    theta_r_rad: Any,
    omega_r_rad_s: Any,
    kbar_nm_per_rad: Any,
    *,
    window_s: float = DEFAULT_WINDOW_S,
    min_excitation_rad: float = DEFAULT_MIN_EXCITATION_RAD,
    sign_deadband_rad_s: float = DEFAULT_SIGN_DEADBAND_RAD_S,
    stick_band_rad_s: float = DEFAULT_STICK_BAND_RAD_S,
    prefilter_hz: float = DEFAULT_PREFILTER_HZ,
) -> FloatArray:
    """True stiffness ratio over a trailing window, the estimator's target (SPEC §3.5).

    Parameters
    ----------
    time_s
        Sample instants [s], 1-D, finite, strictly increasing (m,), m >= 2.
    rack_load_nm
        Noise-free rack load of the truth model in rack steer [N·m] (m,),
        inertia term excluded (see the module notes).
    theta_r_rad
        Rack-steer angle ``θ_r`` [rad] (m,).
    omega_r_rad_s
        Rack-steer velocity ``ω_r`` [rad/s] (m,); damping and sign columns.
    kbar_nm_per_rad
        Nominal lateral stiffness ``K̄_r(v)`` [N·m/rad], >= 0: a scalar, or one
        value per sample (m,) for a speed-varying drive.
    window_s
        Length of the trailing window [s], > 0.
    min_excitation_rad
        Smallest RMS of ``θ_r`` over the window at which the ratio is
        reported [rad], >= 0.
    sign_deadband_rad_s
        Dead band of the sign column [rad/s], >= 0; the estimator's default.
    stick_band_rad_s
        ``|ω_r|`` below which a sample adds no row (4.12s) [rad/s], >= 0; the
        estimator's floor; 0 fits every sample.
    prefilter_hz
        Corner of the pre-filter of the rows [Hz], in [0, 100]; the
        estimator's default; 0 leaves the rows unfiltered.  The sample time
        is the median step of ``time_s``.

    Returns
    -------
    numpy.ndarray
        Stiffness ratio ``Δ`` [-] per sample (m,); NaN where it is not
        identifiable (before the first full window, too little excitation, an
        ill-conditioned or singular window; see the module notes).

    Raises
    ------
    ParameterError
        Naming the argument: not 1-D, non-finite, wrong length, time not
        strictly increasing, ``K̄_r < 0``, or a scalar option out of range.
    """
    t, steps, load, theta, omega, kbar = _signals(
        time_s, rack_load_nm, theta_r_rad, omega_r_rad_s, kbar_nm_per_rad
    )
    m = t.shape[0]
    w_len = positive("window_s", window_s)
    min_rms = non_negative("min_excitation_rad", min_excitation_rad)
    deadband = non_negative("sign_deadband_rad_s", sign_deadband_rad_s)
    stick = non_negative("stick_band_rad_s", stick_band_rad_s)
    corner = in_range("prefilter_hz", prefilter_hz, 0.0, 100.0)

    h, load, moving = truth_rows(
        omega, theta, load, kbar, deadband, stick, corner, float(np.median(steps))
    )
    scale = np.sqrt(np.mean(h * h, axis=0))
    scale = np.where(scale > 0.0, scale, 1.0)
    load_scale = float(np.sqrt(np.mean(load * load))) or 1.0
    hs = h / scale
    ys = load / load_scale

    # window [start[k], k]: t_k - window_s < t_j <= t_k (tolerance of 1e-9 steps)
    tol = 1e-9 * float(np.min(steps))
    start = np.searchsorted(t, t - w_len + tol, side="right")
    count = np.arange(1, m + 1) - start
    rows = _window_sums(np.concatenate([[0.0], np.cumsum(moving.astype(np.float64))]), start)
    full = t - w_len + tol >= t[0]

    outer = (hs[:, :, None] * hs[:, None, :]).reshape(m, N_REGRESSORS * N_REGRESSORS)
    zero = np.zeros((1, outer.shape[1]))
    a_mat = _window_sums(np.vstack([zero, np.cumsum(outer, axis=0)]), start)
    a_mat = a_mat.reshape(m, N_REGRESSORS, N_REGRESSORS)
    rhs = _window_sums(
        np.vstack([np.zeros((1, N_REGRESSORS)), np.cumsum(hs * ys[:, None], axis=0)]), start
    )
    theta_sq = _window_sums(np.concatenate([[0.0], np.cumsum(theta * theta)]), start)
    theta_rms = np.sqrt(np.maximum(theta_sq, 0.0) / count)

    ok = full & (rows >= N_REGRESSORS) & (theta_rms >= min_rms)
    diag = np.diagonal(a_mat, axis1=1, axis2=2)
    ok &= np.all(diag > 0.0, axis=1)
    out = np.full(m, np.nan)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    a_ok = a_mat[idx]
    d = np.sqrt(diag[idx])
    unit = a_ok / (d[:, :, None] * d[:, None, :])  # unit diagonal (Jacobi scaling)
    cond = np.linalg.cond(unit)
    good = np.isfinite(cond) & (cond <= MAX_CONDITION)
    idx = idx[good]
    if idx.size == 0:
        return out
    d = d[good]
    z = np.linalg.solve(unit[good], (rhs[idx] / d)[:, :, None])[:, :, 0]
    coef = z / d  # coefficients of the scaled columns
    ratio = coef[:, 2] * load_scale / scale[2]  # Δ: the K̄ θ column carries K̄ already
    out[idx] = np.where(np.isfinite(ratio), ratio, np.nan)
    return out


def half_cycle_window_s(frequency_hz: float, target_s: float = 3.0) -> float:
    """Window closest to ``target_s`` that spans a whole number of half-cycles.

    A truth window over a non-integer number of half-cycles of a periodic
    manoeuvre makes the fitted ratio ripple by 1–2 % (SPEC §3.5 trap).

    Parameters
    ----------
    frequency_hz
        Manoeuvre frequency [Hz], > 0.
    target_s
        Wanted window length [s], > 0.

    Returns
    -------
    float
        ``n / (2 f)`` [s] with the integer ``n >= 1`` nearest to
        ``2 f target_s`` (a tie goes to the longer window).

    Raises
    ------
    ParameterError
        Naming the argument that is not finite and positive.
    """
    f = positive("frequency_hz", frequency_hz)
    target = positive("target_s", target_s)
    half = 0.5 / f
    n = max(1, math.floor(target / half + 0.5))
    return n * half
