"""Convergence metrics of an estimator against the true value.

Time to enter and stay within a band of the truth, RMSE, bias and final
error.  Pure functions on arrays: time in [s]; estimate and truth in the same
(any) unit, e.g. the stiffness ratio [-].  The truth may be a constant or a
per-sample array; NaN truth samples mark instants where the true value is
unknown and are left out of every metric.

The band
--------
The estimator's score uses the band ``|estimate − truth| <= max(REL_BAND·|truth|,
ABS_BAND)`` (:func:`band_half_width`): 10 % of the truth, but never narrower
than 0.02 in the ratio, so that a truth near zero (ice, 0.01–0.04) does not
turn errors of a few thousandths into a failure.

Convergence against a settled truth
-----------------------------------
A truth fitted over a trailing window (:mod:`sbw_eval.stack.truth`) lags a
change of the road by up to its window; a convergence time measured against
it cannot be shorter than the window.  :func:`settled_convergence_time_s`
therefore measures against one constant, the *settled* truth of the scored
interval (a value given by the caller, e.g. a fit over a whole road
segment, or by default the last known truth sample of the interval, whose
window lies inside the interval when the interval is longer than the
window): the time from the interval start until the estimate enters the band
around that value and stays in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.validation import finite, finite_array, non_negative, positive

FloatArray = npt.NDArray[np.float64]

REL_BAND = 0.1
"""Relative half-width of the estimator's convergence band [-]."""
ABS_BAND = 0.02
"""Least half-width of the convergence band, in the estimate's unit (ratio) [-]."""


def band_half_width(truth: Any, rel_band: float = REL_BAND, abs_band: float = ABS_BAND) -> Any:
    """Half-width of the convergence band, ``max(rel_band·|truth|, abs_band)``.

    Parameters
    ----------
    truth
        True value(s), in the estimate's unit.
    rel_band
        Relative half-width [-], >= 0.
    abs_band
        Least half-width, in the estimate's unit, >= 0.

    Returns
    -------
    float or numpy.ndarray
        The half-width per truth value (same shape as ``truth``).
    """
    return np.maximum(rel_band * np.abs(np.asarray(truth, dtype=np.float64)), abs_band)


@dataclass(frozen=True)
class _Scored:
    """The samples a metric is computed over."""

    index: npt.NDArray[np.intp]  # positions in the original series
    time_s: FloatArray
    estimate: FloatArray
    truth: FloatArray
    start_s: float


def _scored(time_s: Any, estimate: Any, truth: Any, start_s: float | None) -> _Scored:
    """Validate the inputs and keep the samples from ``start_s`` with known truth."""
    t = finite_array("time_s", time_s, ndim=1)
    if t.size < 1:
        raise ParameterError("time_s", "needs at least 1 sample, got 0")
    if np.any(np.diff(t) <= 0.0):
        bad = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise ParameterError("time_s", f"must be strictly increasing; entry {bad + 1} is not")
    est = finite_array("estimate", estimate, ndim=1)
    if est.size != t.size:
        raise ParameterError(
            "estimate", f"must have the same length as time_s ({t.size}), got {est.size}"
        )
    try:
        tr = np.asarray(truth, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError("truth", f"must be a real number or array ({exc})") from None
    if tr.ndim == 0:
        tr = np.full(t.size, float(tr))
    elif tr.ndim != 1 or tr.size != t.size:
        raise ParameterError(
            "truth", f"must be a scalar or have the length of time_s ({t.size}), got {tr.shape}"
        )
    if np.any(np.isinf(tr)):
        bad = int(np.flatnonzero(np.isinf(tr))[0])
        raise ParameterError("truth", f"must be finite or NaN (unknown); entry {bad} is {tr[bad]}")
    if start_s is None:
        start = float(t[0])
    else:
        start = finite("start_s", start_s)
        if start > t[-1]:
            raise ParameterError(
                "start_s", f"must not be after the last sample ({t[-1]:g} s), got {start:g}"
            )
    keep = np.flatnonzero((t >= start) & np.isfinite(tr))
    return _Scored(index=keep, time_s=t[keep], estimate=est[keep], truth=tr[keep], start_s=start)


def _require_samples(s: _Scored, metric: str) -> None:
    """Raise if no sample is left to score."""
    if s.index.size == 0:
        raise SimulationError(
            f"{metric}: no sample from start_s={s.start_s:g} s has a known (finite) truth"
        )


def convergence_time_s(
    time_s: Any,
    estimate: Any,
    truth: Any,
    band: float = 0.1,
    start_s: float | None = None,
    abs_band: float = 0.0,
) -> float | None:
    """Time from ``start_s`` until the estimate enters and stays in a band [s].

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    estimate
        Estimated value per sample (finite).
    truth
        True value, a scalar or one per sample; NaN where it is unknown.
    band
        Relative half-width of the band [-]: the estimate is inside when
        ``|estimate − truth| <= max(band·|truth|, abs_band)``.
    start_s
        Start of the scored interval [s]; ``None`` takes the first sample.
    abs_band
        Least half-width of the band, in the estimate's unit, >= 0; 0 (the
        default) gives a purely relative band.

    Returns
    -------
    float or None
        Convergence time, measured from ``start_s`` [s]; ``None`` when the
        estimate is outside the band at the last scored sample.

    Raises
    ------
    SimulationError
        If no sample from ``start_s`` on has a known truth.

    Notes
    -----
    Only samples at or after ``start_s`` with finite truth are scored.  The
    estimate has converged at the start of the last unbroken run of inside
    samples that reaches the last scored sample.  When the sample before that
    run is its direct predecessor (no unknown-truth gap), the entry instant is
    interpolated linearly on the margin ``|e| − band·|truth|`` between the two
    samples; otherwise it is the time of the run's first sample.  An estimate
    inside the band from the first scored sample gives that sample's time minus
    ``start_s``.  With ``truth == 0`` and ``abs_band == 0`` the band is empty
    and only an exact estimate is inside.  For ``estimate = x·(1 + exp(−t/τ))`` and constant
    ``x ≠ 0`` the result is ``τ·ln(1/band)``.
    """
    width = positive("band", band)
    floor = non_negative("abs_band", abs_band)
    s = _scored(time_s, estimate, truth, start_s)
    _require_samples(s, "convergence_time_s")
    return _entry_time_s(s, width, floor)


def _entry_time_s(s: _Scored, width: float, floor: float) -> float | None:
    """:func:`convergence_time_s` of validated samples (its Notes)."""
    margin = np.abs(s.estimate - s.truth) - band_half_width(s.truth, width, floor)
    inside = margin <= 0.0
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return float(s.time_s[0] - s.start_s)
    j = int(outside[-1]) + 1  # first sample of the final inside run
    if s.index[j] - s.index[j - 1] == 1:
        m0, m1 = margin[j - 1], margin[j]
        frac = m0 / (m0 - m1)
        t_enter = s.time_s[j - 1] + frac * (s.time_s[j] - s.time_s[j - 1])
    else:
        t_enter = s.time_s[j]
    return float(t_enter - s.start_s)


def settled_convergence_time_s(
    time_s: Any,
    estimate: Any,
    truth: Any,
    start_s: float | None = None,
    settled_truth: float | None = None,
) -> float | None:
    """Time from ``start_s`` until the estimate stays in the band of the settled truth [s].

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    estimate
        Estimated value per sample (finite).
    truth
        True value, a scalar or one per sample; NaN where it is unknown.
        Only used to find the settled truth when ``settled_truth`` is
        ``None``.
    start_s
        Start of the scored interval (a segment entry, a friction step) [s];
        ``None`` takes the first sample.
    settled_truth
        The settled true value of the interval; ``None`` takes the last
        known (finite) truth sample at or after ``start_s``.

    Returns
    -------
    float or None
        Time from ``start_s`` [s] at which the estimate enters the band
        :func:`band_half_width` around the settled truth for good; ``None``
        when it is outside at the last sample.

    Raises
    ------
    SimulationError
        If ``settled_truth`` is ``None`` and no sample from ``start_s`` on has
        a known truth.
    ParameterError
        If ``settled_truth`` is not finite.

    Notes
    -----
    Every sample from ``start_s`` on is scored against the one settled value,
    so the result does not carry the delay of a windowed truth: an estimate
    that is right from the start gives the first sample's time minus
    ``start_s``.  For ``estimate = x·(1 + exp(−t/τ))`` and ``x >= 0.2`` the
    result is ``τ·ln(1/REL_BAND)``.
    """
    if settled_truth is None:
        s = _scored(time_s, estimate, truth, start_s)
        _require_samples(s, "settled_convergence_time_s")
        target = float(s.truth[-1])
    else:
        target = finite("settled_truth", settled_truth)
    return convergence_time_s(
        time_s, estimate, target, band=REL_BAND, start_s=start_s, abs_band=ABS_BAND
    )


@dataclass(frozen=True)
class SettledScores:
    """The estimator's scores against one settled truth (:func:`settled_scores`)."""

    convergence_time_s: float | None
    """:func:`settled_convergence_time_s` [s] (``None``: outside the band at the end)."""
    rmse: float
    """:func:`rmse`, in the estimate's unit."""
    bias: float
    """:func:`bias`, in the estimate's unit."""
    final_error: float
    """:func:`final_error`, in the estimate's unit."""


def settled_scores(
    time_s: Any, estimate: Any, settled_truth: float, start_s: float | None = None
) -> SettledScores:
    """Convergence time, RMSE, bias and final error against one settled truth, at once.

    The values of ``settled_convergence_time_s(time_s, estimate, settled_truth,
    start_s, settled_truth)``, ``rmse``, ``bias`` and ``final_error`` of
    ``(time_s, estimate, settled_truth, start_s)``, bit for bit (the same
    functions of the validated samples), with the inputs validated once instead of four times (what
    the segment scorer asks of every identifiable segment).

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    estimate
        Estimated value per sample (finite).
    settled_truth
        The settled true value of the interval (finite).
    start_s
        Start of the scored interval [s]; ``None`` takes the first sample.

    Raises
    ------
    ParameterError
        As the four functions do (``settled_truth`` not finite, bad samples).
    SimulationError
        If no sample is at or after ``start_s``.
    """
    target = finite("settled_truth", settled_truth)
    s = _scored(time_s, estimate, target, start_s)
    _require_samples(s, "settled_scores")
    return SettledScores(
        convergence_time_s=_entry_time_s(s, REL_BAND, ABS_BAND),
        rmse=_rmse(s),
        bias=_bias(s),
        final_error=_final_error(s),
    )


def rmse(time_s: Any, estimate: Any, truth: Any, start_s: float | None = None) -> float:
    """Root-mean-square error of the estimate, in the estimate's unit.

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    estimate
        Estimated value per sample (finite).
    truth
        True value, a scalar or one per sample; NaN where it is unknown.
    start_s
        Start of the scored interval [s]; ``None`` takes the first sample.

    Returns
    -------
    float
        ``sqrt(mean((estimate − truth)²))`` over the scored samples.

    Raises
    ------
    SimulationError
        If no sample from ``start_s`` on has a known truth.

    Notes
    -----
    Scored samples: at or after ``start_s``, with finite truth; each sample
    weighs the same (uniform sampling is assumed).
    """
    s = _scored(time_s, estimate, truth, start_s)
    _require_samples(s, "rmse")
    return _rmse(s)


def _rmse(s: _Scored) -> float:
    """:func:`rmse` of validated samples."""
    return float(np.sqrt(np.mean((s.estimate - s.truth) ** 2)))


def bias(time_s: Any, estimate: Any, truth: Any, start_s: float | None = None) -> float:
    """Mean error of the estimate, in the estimate's unit.

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    estimate
        Estimated value per sample (finite).
    truth
        True value, a scalar or one per sample; NaN where it is unknown.
    start_s
        Start of the scored interval [s]; ``None`` takes the first sample.

    Returns
    -------
    float
        ``mean(estimate − truth)`` over the scored samples; positive when the
        estimate is too high.

    Raises
    ------
    SimulationError
        If no sample from ``start_s`` on has a known truth.

    Notes
    -----
    Scored samples: at or after ``start_s``, with finite truth.
    """
    s = _scored(time_s, estimate, truth, start_s)
    _require_samples(s, "bias")
    return _bias(s)


def _bias(s: _Scored) -> float:
    """:func:`bias` of validated samples."""
    return float(np.mean(s.estimate - s.truth))


def final_error(time_s: Any, estimate: Any, truth: Any, start_s: float | None = None) -> float:
    """Error of the estimate at the last sample with known truth, in its unit.

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    estimate
        Estimated value per sample (finite).
    truth
        True value, a scalar or one per sample; NaN where it is unknown.
    start_s
        Start of the scored interval [s]; ``None`` takes the first sample.

    Returns
    -------
    float
        ``estimate − truth`` at the last scored sample.

    Raises
    ------
    SimulationError
        If no sample from ``start_s`` on has a known truth.

    Notes
    -----
    Scored samples: at or after ``start_s``, with finite truth.
    """
    s = _scored(time_s, estimate, truth, start_s)
    _require_samples(s, "final_error")
    return _final_error(s)


def _final_error(s: _Scored) -> float:
    """:func:`final_error` of validated samples."""
    return float(s.estimate[-1] - s.truth[-1])
