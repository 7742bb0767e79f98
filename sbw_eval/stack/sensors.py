"""Sensor chain of the hand wheel and the rack: (5.1a), (5.2b), (5.3).

The angle is sampled every ``T`` and quantized by rounding to the resolution
``Δ`` (5.1a), held between samples; the velocity is the backward finite
difference of the quantized angle (5.2b), low-pass filtered by a first-order
IIR filter (5.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from sbw_eval.stack.jit import njit
from sbw_eval.validation import in_range, positive

DEG = np.pi / 180.0
"""One degree [rad]."""


@dataclass(frozen=True, kw_only=True)
class SensorParams:
    """Angle sensor and velocity estimator (Table 2 defaults).

    Attributes
    ----------
    resolution_rad
        Quantization step ``Δ_s`` [rad]; default 0.1 deg.
    sample_time_s
        Sampling period ``T`` [s]; default 1 ms.
    iir_gamma
        IIR filter coefficient ``γ`` [-], in [0, 1).
    """

    resolution_rad: float = 0.1 * DEG
    sample_time_s: float = 1e-3
    iir_gamma: float = 0.93

    def __post_init__(self) -> None:
        positive("resolution_rad", self.resolution_rad)
        in_range("sample_time_s", self.sample_time_s, 0.0, 1.0, low_open=True)
        in_range("iir_gamma", self.iir_gamma, 0.0, 1.0, high_open=True)


@njit
def quantize(value: float, resolution: float) -> float:
    """Quantize by rounding to the nearest level, (5.1a).

    Parameters
    ----------
    value
        Continuous signal [any unit].
    resolution
        Quantization step ``Δ`` [same unit], > 0.

    Returns
    -------
    float
        ``Δ · floor(value/Δ + 1/2)``.
    """
    return resolution * np.floor(value / resolution + 0.5)  # (5.1a)


@njit
def fd_velocity(sensed: float, sensed_prev: float, sample_time: float) -> float:
    """Backward finite difference of two consecutive samples, (5.2b)."""
    return (sensed - sensed_prev) / sample_time  # (5.2b)


@njit
def iir_lowpass(filtered_prev: float, raw: float, gamma: float) -> float:
    """First-order IIR low-pass, (5.3): ``γ y[h-1] + (1-γ) x[h]``."""
    return gamma * filtered_prev + (1.0 - gamma) * raw  # (5.3)


def velocity_estimate_response(
    frequency_hz: np.ndarray, gamma: float, sample_time_s: float
) -> np.ndarray:
    """Frequency response of the sampled FD + IIR velocity estimate.

    Parameters
    ----------
    frequency_hz
        Frequencies [Hz], below the Nyquist frequency.
    gamma
        IIR coefficient [-].
    sample_time_s
        Sampling period ``T`` [s].

    Returns
    -------
    numpy.ndarray
        Complex ratio ``D(jω)`` of the estimated to the true velocity
        (quantization ignored).  ``D → 1`` as ``ω → 0``.

    Notes
    -----
    The estimator is the filter ``(1-γ)(1 - z⁻¹) / (T (1 - γ z⁻¹))`` acting on
    the sampled angle; the true velocity is ``jω θ``.  Evaluated with
    :func:`scipy.signal.freqz`.
    """
    f = np.asarray(frequency_hz, dtype=np.float64)
    w = 2.0 * np.pi * f * sample_time_s
    b = np.array([1.0 - gamma, -(1.0 - gamma)]) / sample_time_s
    a = np.array([1.0, -gamma])
    _, h = signal.freqz(b, a, worN=w)
    return np.asarray(h / (1j * 2.0 * np.pi * f))


@njit
def sense_and_filter(
    value: float,
    sensed_prev: float,
    filtered_prev: float,
    resolution: float,
    inv_resolution: float,
    inv_sample_time: float,
    gamma: float,
) -> tuple[float, float]:
    """One sample of the whole chain, (5.1a), (5.2b), (5.3), with inverses precomputed.

    Parameters
    ----------
    value
        Continuous angle [rad].
    sensed_prev, filtered_prev
        Previous quantized angle [rad] and filtered velocity [rad/s].
    resolution, inv_resolution
        ``Δ`` [rad] and ``1/Δ`` [1/rad].
    inv_sample_time
        ``1/T`` [1/s].
    gamma
        IIR coefficient [-].

    Returns
    -------
    tuple of float
        Quantized angle [rad] and filtered velocity [rad/s].
    """
    sensed = resolution * np.floor(value * inv_resolution + 0.5)  # (5.1a)
    raw = (sensed - sensed_prev) * inv_sample_time  # (5.2b)
    return sensed, gamma * filtered_prev + (1.0 - gamma) * raw  # (5.3)
