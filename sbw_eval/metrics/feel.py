"""Steering-feel metrics of a hand-wheel time history.

On-centre (weave) metrics after ISO 13674-1 and Norman (1984): torque at
0 deg, torque gradient, hysteresis and steering sensitivity; transition-ramp
metrics after ISO 13674-2; the RMS of the high-frequency torque content.
Pure functions on arrays: hand-wheel angle in [rad], torque in [N·m], rate in
[rad/s], time in [s]; results are in the units their names say.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from scipy import signal as sps

from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.validation import finite_array, in_range, positive

FloatArray = npt.NDArray[np.float64]

#: Standard gravity [m/s²], used to express lateral acceleration in g.
STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class Hysteresis:
    """Hysteresis of a torque–angle weave loop.

    Attributes
    ----------
    loop_area_nm_deg
        Mean area enclosed by the torque–angle loop per full cycle [N·m·deg].
    torque_width_nm
        Torque on the rising-angle branch minus torque on the falling-angle
        branch at 0 deg, averaged over the crossings [N·m].
    angle_width_deg
        Angle on the falling-angle branch minus angle on the rising-angle
        branch at zero torque, averaged over the crossings [deg].
    """

    loop_area_nm_deg: float
    torque_width_nm: float
    angle_width_deg: float


@dataclass(frozen=True)
class TransitionMetrics:
    """Metrics of a constant-rate transition ramp.

    All values are taken in the direction of the ramp, so a ramp to the left
    gives the same (positive) numbers as its mirror image to the right.

    Attributes
    ----------
    ramp_rate_dps
        Magnitude of the least-squares angle rate over the ramp [deg/s].
    torque_deadband_deg
        Angle at which the torque first exceeds 10 % of its final value [deg].
    torque_at_5deg_nm
        Torque when the angle first reaches 5 deg [N·m].
    torque_at_10deg_nm
        Torque when the angle first reaches 10 deg [N·m].
    gradient_5_to_10deg_nm_per_deg
        Secant torque gradient between 5 and 10 deg [N·m/deg].
    """

    ramp_rate_dps: float
    torque_deadband_deg: float
    torque_at_5deg_nm: float
    torque_at_10deg_nm: float
    gradient_5_to_10deg_nm_per_deg: float


def _series(field: str, values: Any, min_len: int = 2) -> FloatArray:
    """Return a finite 1-D float array of at least ``min_len`` samples."""
    arr = finite_array(field, values, ndim=1)
    if arr.size < min_len:
        raise ParameterError(field, f"needs at least {min_len} samples, got {arr.size}")
    return arr


def _same_length(field: str, values: Any, reference: FloatArray, ref_field: str) -> FloatArray:
    """Return a finite 1-D float array as long as ``reference``."""
    arr = finite_array(field, values, ndim=1)
    if arr.size != reference.size:
        raise ParameterError(
            field, f"must have the same length as {ref_field} ({reference.size}), got {arr.size}"
        )
    return arr


def _increasing_time(field: str, values: Any, min_len: int = 2) -> FloatArray:
    """Return a finite, strictly increasing 1-D time array."""
    t = _series(field, values, min_len)
    if np.any(np.diff(t) <= 0.0):
        bad = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise ParameterError(field, f"must be strictly increasing; entry {bad + 1} is not")
    return t


@dataclass(frozen=True)
class _Crossings:
    """Zero crossings of a series: fractional sample position and direction."""

    index: FloatArray  # fractional sample index of each crossing [-]
    direction: npt.NDArray[np.int8]  # +1 rising, -1 falling


def _zero_crossings(x: FloatArray) -> _Crossings:
    """Crossings of ``x`` through zero, located by linear interpolation.

    A sample exactly at zero belongs to the non-positive side, so a series
    that touches zero from below and turns back does not cross.
    """
    pos = x > 0.0
    i = np.flatnonzero(pos[:-1] != pos[1:])
    frac = x[i] / (x[i] - x[i + 1])
    direction = np.where(pos[i + 1], 1, -1).astype(np.int8)
    return _Crossings(index=i + frac, direction=direction)


def _at(values: FloatArray, index: FloatArray) -> FloatArray:
    """Linear interpolation of ``values`` at fractional sample indices."""
    return np.interp(index, np.arange(values.size, dtype=np.float64), values)


def torque_at_zero_angle_nm(angle_rad: Any, torque_nm: Any) -> float:
    """Mean absolute torque at the zero crossings of the angle [N·m].

    Parameters
    ----------
    angle_rad
        Hand-wheel angle per sample [rad].
    torque_nm
        Hand-wheel torque per sample [N·m].

    Returns
    -------
    float
        Torque at 0 deg [N·m].

    Raises
    ------
    SimulationError
        If the angle crosses zero fewer than two times.

    Notes
    -----
    The on-centre torque offset of a weave (ISO 13674-1; Norman 1984):
    ``mean_j |T(t_j)|`` over the instants ``t_j`` at which the angle crosses
    zero, both ``t_j`` and ``T(t_j)`` found by linear interpolation between the
    samples either side.  For ``T = k·θ + F·sign(θ̇)`` it equals ``F``.
    """
    angle = _series("angle_rad", angle_rad)
    torque = _same_length("torque_nm", torque_nm, angle, "angle_rad")
    cross = _zero_crossings(angle)
    if cross.index.size < 2:
        raise SimulationError(
            f"torque at zero angle needs at least 2 zero crossings of the angle, "
            f"got {cross.index.size}; is this a weave around 0 deg?"
        )
    return float(np.mean(np.abs(_at(torque, cross.index))))


def torque_gradient_nm_per_deg(
    angle_rad: Any, torque_nm: Any, rate_rad_s: Any, window_deg: float
) -> float:
    """On-centre torque gradient (stiffness) [N·m/deg].

    Parameters
    ----------
    angle_rad
        Hand-wheel angle per sample [rad].
    torque_nm
        Hand-wheel torque per sample [N·m].
    rate_rad_s
        Hand-wheel rate per sample [rad/s]; only its sign is used.
    window_deg
        Half-width of the on-centre window [deg]; samples with
        ``|angle| <= window_deg`` enter the fit.

    Returns
    -------
    float
        The fitted gradient ``k`` [N·m/deg].

    Raises
    ------
    ParameterError
        If fewer than three samples lie in the window, or their angles do not
        span a range (``window_deg`` is named).

    Notes
    -----
    Least-squares fit of ``T ≈ k·θ_deg + h·sign(θ̇) + c`` over the samples in
    the window; ``h`` absorbs the hysteresis (friction) and ``c`` an offset, so
    ``k`` is the slope of the mid-line of the loop.  When the rate has one
    sign only throughout the window, the ``h`` term cannot be told from ``c``
    and is dropped.
    """
    angle = _series("angle_rad", angle_rad)
    torque = _same_length("torque_nm", torque_nm, angle, "angle_rad")
    rate = _same_length("rate_rad_s", rate_rad_s, angle, "angle_rad")
    window = positive("window_deg", window_deg)
    angle_deg = np.rad2deg(angle)
    inside = np.abs(angle_deg) <= window
    n = int(np.count_nonzero(inside))
    if n < 3:
        raise ParameterError(
            "window_deg",
            f"window of ±{window:g} deg holds {n} sample(s); at least 3 are needed",
        )
    x = angle_deg[inside]
    if np.ptp(x) == 0.0:
        raise ParameterError("window_deg", "the samples in the window all have the same angle")
    s = np.sign(rate[inside])
    columns = [x, np.ones_like(x)]
    if np.any(s > 0) and np.any(s < 0):
        columns.append(s)
    coef, *_ = np.linalg.lstsq(np.column_stack(columns), torque[inside], rcond=None)
    return float(coef[0])


def hysteresis(angle_rad: Any, torque_nm: Any) -> Hysteresis:
    """Hysteresis of the torque–angle loop of a weave.

    Parameters
    ----------
    angle_rad
        Hand-wheel angle per sample [rad].
    torque_nm
        Hand-wheel torque per sample [N·m].

    Returns
    -------
    Hysteresis
        Loop area [N·m·deg], torque width [N·m] and angle width [deg].

    Raises
    ------
    SimulationError
        If the angle completes no full cycle (fewer than three zero crossings),
        or the torque does not cross zero on both branches.

    Notes
    -----
    *Loop area*: a cycle runs from one zero crossing of the angle to the next
    crossing in the same direction (crossings ``0→2``, ``2→4``, …); its polygon
    is the interpolated crossing point, the samples in between and the closing
    crossing point, in the (angle [deg], torque [N·m]) plane.  The area is the
    absolute shoelace sum ``|Σ (x_i·y_{i+1} − x_{i+1}·y_i)| / 2``, averaged over
    the cycles.  For ``T = k·θ + F·sign(θ̇)`` and amplitude ``A`` [deg] it
    equals ``4·F·A``.

    *Torque width*: mean torque at the rising zero crossings of the angle minus
    mean torque at the falling ones (``2·F`` in the example above).

    *Angle width*: at each zero crossing of the torque, the interpolated angle
    is assigned to the rising or falling branch by the sign of the angle
    change over that sample interval (intervals without angle change are
    skipped); the result is the mean angle on the falling branch minus that on
    the rising branch (``2·F/k`` in the example above).  Use a clean
    (filtered) weave: noise that makes extra crossings biases all three.
    """
    angle = _series("angle_rad", angle_rad)
    torque = _same_length("torque_nm", torque_nm, angle, "angle_rad")
    angle_deg = np.rad2deg(angle)
    cross = _zero_crossings(angle)
    if cross.index.size < 3:
        raise SimulationError(
            f"hysteresis needs a full weave cycle (3 zero crossings of the angle), "
            f"got {cross.index.size}"
        )
    torque_cross = _at(torque, cross.index)

    areas = []
    for j in range(0, cross.index.size - 2, 2):
        a, b = cross.index[j], cross.index[j + 2]
        inner = np.arange(math.floor(a) + 1, math.floor(b) + 1)
        x = np.concatenate(([0.0], angle_deg[inner], [0.0]))
        y = np.concatenate(([torque_cross[j]], torque[inner], [torque_cross[j + 2]]))
        # shoelace sum, rounded once (math.fsum): not through BLAS, whose kernel varies per CPU
        areas.append(0.5 * abs(math.fsum(x * np.roll(y, -1) - np.roll(x, -1) * y)))

    rising = cross.direction > 0
    torque_width = float(np.mean(torque_cross[rising]) - np.mean(torque_cross[~rising]))

    tcross = _zero_crossings(torque)
    seg = np.floor(tcross.index).astype(np.intp)
    seg = np.minimum(seg, angle.size - 2)
    moving = np.sign(angle_deg[seg + 1] - angle_deg[seg])
    angle_at = _at(angle_deg, tcross.index)
    if not (np.any(moving > 0) and np.any(moving < 0)):
        raise SimulationError(
            "hysteresis needs the torque to cross zero on both the rising and the "
            "falling branch of the angle"
        )
    angle_width = float(np.mean(angle_at[moving < 0]) - np.mean(angle_at[moving > 0]))
    return Hysteresis(
        loop_area_nm_deg=float(np.mean(areas)),
        torque_width_nm=torque_width,
        angle_width_deg=angle_width,
    )


def steering_sensitivity_g_per_100deg(
    angle_rad: Any, lateral_acc_mps2: Any, window_deg: float | None = None
) -> float:
    """Steering sensitivity: lateral acceleration per hand-wheel angle [g/100 deg].

    Parameters
    ----------
    angle_rad
        Hand-wheel angle per sample [rad].
    lateral_acc_mps2
        Vehicle lateral acceleration per sample [m/s²].
    window_deg
        Half-width of the fit window [deg]; ``None`` fits all samples.

    Returns
    -------
    float
        The sensitivity [g/100 deg].

    Raises
    ------
    ParameterError
        If fewer than two samples with distinct angles lie in the window.

    Notes
    -----
    Least-squares fit of ``a_y / g ≈ s·θ_deg + c`` over the samples with
    ``|θ| <= window_deg``, with ``g = 9.80665 m/s²``; the result is ``100·s``.
    """
    angle = _series("angle_rad", angle_rad)
    acc = _same_length("lateral_acc_mps2", lateral_acc_mps2, angle, "angle_rad")
    angle_deg = np.rad2deg(angle)
    if window_deg is None:
        inside = np.ones(angle.size, dtype=bool)
        field = "angle_rad"
    else:
        inside = np.abs(angle_deg) <= positive("window_deg", window_deg)
        field = "window_deg"
    x = angle_deg[inside]
    if x.size < 2 or np.ptp(x) == 0.0:
        raise ParameterError(
            field, f"the fit needs at least 2 samples with distinct angles, got {x.size} sample(s)"
        )
    slope, _ = np.polyfit(x, acc[inside] / STANDARD_GRAVITY_MPS2, 1)
    return float(100.0 * slope)


def band_rms(
    signal: Any, sample_time_s: float, band_hz: tuple[float, float] = (5.0, 50.0)
) -> float:
    """RMS of a signal's content in a frequency band, in the signal's unit.

    Parameters
    ----------
    signal
        Uniformly sampled signal.
    sample_time_s
        Sample period [s].
    band_hz
        Lower and upper band edges [Hz], ``0 < low < high < Nyquist``.

    Returns
    -------
    float
        RMS of the band-passed signal.

    Raises
    ------
    ParameterError
        If the band is outside ``(0, Nyquist)`` (``band_hz``), or the signal is
        too short for the zero-phase filter's padding (``signal``).

    Notes
    -----
    The signal is band-passed by a 4th-order Butterworth filter (second-order
    sections, ``scipy.signal.butter(4, band_hz, 'bandpass', output='sos')``)
    applied forward and backward (``scipy.signal.sosfiltfilt``, zero phase,
    squared magnitude response); the result is ``sqrt(mean(y²))``.  A sine of
    amplitude ``a`` well inside the band gives ``a/√2``.
    """
    dt = positive("sample_time_s", sample_time_s)
    nyquist = 0.5 / dt
    try:
        low_in, high_in = band_hz
    except (TypeError, ValueError):
        raise ParameterError("band_hz", f"must be a pair (low, high), got {band_hz!r}") from None
    low = in_range("band_hz", low_in, 0.0, nyquist, low_open=True, high_open=True)
    high = in_range("band_hz", high_in, 0.0, nyquist, low_open=True, high_open=True)
    if not low < high:
        raise ParameterError("band_hz", f"low edge {low:g} must be below high edge {high:g}")
    fs = 1.0 / dt
    return _zero_phase_rms(_bandpass(low, high, fs).copy(), signal, _bandpass_zi(low, high, fs))


@functools.lru_cache(maxsize=32)
def _bandpass(low_hz: float, high_hz: float, fs_hz: float) -> Any:
    """Second-order sections of :func:`band_rms`'s band pass (designed once per band and rate)."""
    sos = sps.butter(4, [low_hz, high_hz], btype="bandpass", fs=fs_hz, output="sos")
    sos.setflags(write=False)  # the cached design itself is never handed out
    return sos


@functools.lru_cache(maxsize=32)
def _bandpass_zi(low_hz: float, high_hz: float, fs_hz: float) -> Any:
    """``scipy.signal.sosfilt_zi`` of :func:`_bandpass` (solved once per band and rate)."""
    zi = sps.sosfilt_zi(_bandpass(low_hz, high_hz, fs_hz).copy())
    zi.setflags(write=False)
    return zi


@numba.njit(cache=True)  # no contraction (fastmath): the bits of scipy's separate * and +
def _sosfilt_in_place(sos: Any, x: Any, z: Any) -> None:
    """``scipy.signal.sosfilt`` of ``x`` in place from the state ``z`` (updated).

    The direct form II transposed of scipy's own loop, the same products and
    sums in the same order per sample and section, so the same bits.
    """
    for n in range(x.size):
        x_cur = x[n]
        for s in range(sos.shape[0]):
            x_new = sos[s, 0] * x_cur + z[s, 0]
            z[s, 0] = sos[s, 1] * x_cur - sos[s, 4] * x_new + z[s, 1]
            z[s, 1] = sos[s, 2] * x_cur - sos[s, 5] * x_new
            x_cur = x_new
        x[n] = x_cur


@numba.njit(cache=True)
def _forward_backward(sos: Any, zi: Any, ext: Any) -> Any:
    """Forward from ``zi · ext[0]``, then backward from ``zi · y[-1]``; a new array."""
    y = ext.copy()
    _sosfilt_in_place(sos, y, zi * y[0])
    r = y[::-1].copy()
    _sosfilt_in_place(sos, r, zi * r[0])
    return r[::-1].copy()


def zero_phase_filter(sos: Any, zi: Any, x: FloatArray, padlen: int) -> FloatArray:
    """``scipy.signal.sosfiltfilt(sos, x, padlen=padlen)`` (odd extension), ``zi`` given.

    ``sosfiltfilt`` solves for the steady-state initial conditions of the
    sections (``scipy.signal.sosfilt_zi``, a linear solve per section) on
    every call; a design used run after run has them solved once
    (``zi = sosfilt_zi(sos)``, :func:`_bandpass_zi`).  The steps are
    ``sosfiltfilt``'s own — odd extension by ``padlen`` samples at both ends,
    :func:`scipy.signal.sosfilt` forward from ``zi · ext[0]``, backward from
    ``zi · y[-1]``, the extension cut off — with both passes in one compiled
    call (:func:`_sosfilt_in_place`, scipy's loop: about 0.1 ms of its
    argument handling per pass saved), so the result is the same array, bit
    for bit (tested against ``sosfiltfilt``).

    Parameters
    ----------
    sos
        Second-order sections ``(n_sections, 6)``, ``sos[:, 3] == 1`` (a Butterworth design's).
    zi
        ``scipy.signal.sosfilt_zi(sos)``, ``(n_sections, 2)``.
    x
        1-D float64 signal, longer than ``padlen``.
    padlen
        Samples of odd extension at each end [-], ``0 <= padlen < x.size``.
    """
    if padlen > 0:
        ext = np.concatenate(
            (2 * x[0:1] - x[padlen:0:-1], x, 2 * x[-1:] - x[-2 : -(padlen + 2) : -1])
        )
    else:
        ext = np.array(x, dtype=np.float64)
    y = _forward_backward(
        np.ascontiguousarray(sos, dtype=np.float64), np.ascontiguousarray(zi, dtype=np.float64), ext
    )
    out: FloatArray = y[padlen:-padlen] if padlen > 0 else y
    return out


def highpass_rms(signal: Any, sample_time_s: float, low_hz: float) -> float:
    """RMS of a signal's content above ``low_hz`` up to the Nyquist frequency.

    Parameters
    ----------
    signal
        Uniformly sampled signal.
    sample_time_s
        Sample period [s].
    low_hz
        Corner frequency [Hz], ``0 < low_hz < Nyquist``.

    Returns
    -------
    float
        RMS of the high-passed signal, in the signal's unit.

    Notes
    -----
    As :func:`band_rms` with a 4th-order Butterworth high pass in place of the
    band pass (forward and backward, zero phase).
    """
    dt = positive("sample_time_s", sample_time_s)
    low = in_range("low_hz", low_hz, 0.0, 0.5 / dt, low_open=True, high_open=True)
    sos = sps.butter(4, low, btype="highpass", fs=1.0 / dt, output="sos")
    return _zero_phase_rms(sos, signal, sps.sosfilt_zi(sos))


def _zero_phase_rms(sos: Any, signal: Any, zi: Any) -> float:
    """``sqrt(mean(y²))`` of ``signal`` filtered forward and backward by ``sos``.

    ``zi`` is :func:`scipy.signal.sosfilt_zi` of ``sos`` (:func:`zero_phase_filter`).
    """
    # sosfiltfilt's default odd-extension padding; the signal must be longer
    n_zero = min(int(np.sum(sos[:, 2] == 0)), int(np.sum(sos[:, 5] == 0)))
    padlen = 3 * (2 * len(sos) + 1 - n_zero)
    x = _series("signal", signal, min_len=padlen + 1)
    y = zero_phase_filter(sos, zi, x, padlen)
    return float(np.sqrt(np.mean(y * y)))


def hf_torque_rms_nm(
    torque_nm: Any, sample_time_s: float, band_hz: tuple[float, float] = (5.0, 50.0)
) -> float:
    """High-frequency torque content: :func:`band_rms` of the torque [N·m].

    Parameters
    ----------
    torque_nm
        Hand-wheel torque per sample [N·m].
    sample_time_s
        Sample period [s].
    band_hz
        Band edges [Hz].

    Returns
    -------
    float
        RMS of the band-passed torque [N·m].

    Notes
    -----
    See :func:`band_rms`; errors name ``signal`` for the torque.
    """
    return band_rms(torque_nm, sample_time_s, band_hz)


def _first_reach(x: FloatArray, level: float) -> float | None:
    """Fractional index at which ``x`` first reaches ``level`` (``None`` if never)."""
    hit = np.flatnonzero(x >= level)
    if hit.size == 0:
        return None
    i = int(hit[0])
    if i == 0:
        return 0.0 if x[0] == level else None
    return (i - 1) + (level - x[i - 1]) / (x[i] - x[i - 1])


def transition_metrics(time_s: Any, angle_rad: Any, torque_nm: Any) -> TransitionMetrics:
    """Metrics of a constant-rate transition ramp starting near 0 deg.

    Parameters
    ----------
    time_s
        Sample times, strictly increasing [s].
    angle_rad
        Hand-wheel angle per sample [rad].
    torque_nm
        Hand-wheel torque per sample [N·m].

    Returns
    -------
    TransitionMetrics
        Ramp rate, torque deadband, torque at 5 and 10 deg, 5–10 deg gradient.

    Raises
    ------
    SimulationError
        If the ramp never passes through 5 or 10 deg (or starts beyond them),
        or the final torque does not act in the ramp direction.

    Notes
    -----
    The ramp direction is the sign of ``θ[-1] − θ[0]``; angle and torque are
    mirrored so that it is positive, and every result is in that direction.

    - ``ramp_rate_dps``: slope of a least-squares line through ``θ_deg(t)``.
    - ``torque_deadband_deg``: the angle, interpolated linearly, at which the
      torque first exceeds ``0.1·T[-1]``.
    - ``torque_at_Xdeg_nm``: the torque, interpolated linearly, where the angle
      first reaches ``X`` deg.
    - ``gradient_5_to_10deg_nm_per_deg``: ``(T(10°) − T(5°)) / 5``.
    """
    t = _increasing_time("time_s", time_s, min_len=3)
    angle = _same_length("angle_rad", angle_rad, t, "time_s")
    torque = _same_length("torque_nm", torque_nm, t, "time_s")
    angle_deg = np.rad2deg(angle)
    direction = 1.0 if angle_deg[-1] >= angle_deg[0] else -1.0
    a = direction * angle_deg
    q = direction * torque
    rate, _ = np.polyfit(t, a, 1)

    final = float(q[-1])
    if final <= 0.0:
        raise SimulationError(
            f"transition ramp: final torque {direction * final:g} N·m does not act in the "
            "ramp direction, so the torque deadband is undefined"
        )
    threshold = 0.1 * final
    above = np.flatnonzero(q > threshold)
    i = int(above[0])
    if i == 0:
        deadband = float(a[0])
    else:
        frac = (threshold - q[i - 1]) / (q[i] - q[i - 1])
        deadband = float(a[i - 1] + frac * (a[i] - a[i - 1]))

    torques = []
    for level in (5.0, 10.0):
        idx = _first_reach(a, level)
        if idx is None:
            raise SimulationError(
                f"transition ramp never passes through {level:g} deg "
                f"(angle runs from {a[0]:g} to {a.max():g} deg in the ramp direction)"
            )
        torques.append(float(_at(q, np.array([idx]))[0]))
    t5, t10 = torques
    return TransitionMetrics(
        ramp_rate_dps=float(abs(rate)),
        torque_deadband_deg=deadband,
        torque_at_5deg_nm=t5,
        torque_at_10deg_nm=t10,
        gradient_5_to_10deg_nm_per_deg=(t10 - t5) / 5.0,
    )
