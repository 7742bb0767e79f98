"""Motion figures of a hand-wheel time history.

Divergence, tail oscillation, limit cycles and stick-slip restarts, and the
return-test indices of Fig. 7.6 (overshoot past the centre, remaining angle).
Pure functions on arrays; the studies and the per-segment scores share them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MotionSummary:
    """What a hand-wheel run did.

    Attributes
    ----------
    final_angle_deg
        Angle at the end of the run [deg].
    tail_peak_to_peak_deg
        Peak-to-peak angle over the tail window [deg].
    max_abs_angle_deg
        Largest ``|angle|`` [deg].
    tail_reversals
        Direction reversals of the wheel in the tail window [-].
    restarts
        Times the wheel started moving again after sticking [-].
    diverged
        The run left the divergence bound or turned non-finite.
    limit_cycle
        Sustained oscillation in the tail: not diverged, at least
        ``min_reversals`` reversals and a peak-to-peak of at least one sensor
        quantum.
    """

    final_angle_deg: float
    tail_peak_to_peak_deg: float
    max_abs_angle_deg: float
    tail_reversals: int
    restarts: int
    diverged: bool
    limit_cycle: bool


def reversals(omega: np.ndarray) -> int:
    """Number of sign changes of the non-zero velocity samples."""
    moving = omega[omega != 0.0]
    if moving.size < 2:
        return 0
    return int(np.count_nonzero(np.diff(np.sign(moving)) != 0))


def summarize_motion(
    theta_rad: np.ndarray,
    omega_rad_s: np.ndarray,
    *,
    sample_time_s: float,
    resolution_rad: float,
    diverged: bool,
    tail_s: float = 2.0,
    min_reversals: int = 4,
) -> MotionSummary:
    """Summarise a run; see :class:`MotionSummary` for the definitions.

    Parameters
    ----------
    theta_rad, omega_rad_s
        True angle [rad] and velocity [rad/s] per sample.
    sample_time_s
        Sample period [s].
    resolution_rad
        Angle sensor quantum [rad], the smallest motion the controller sees.
    diverged
        Whether the kernel stopped the run for divergence.
    tail_s
        Length of the tail window [s].
    min_reversals
        Reversals in the tail that make a limit cycle (two full cycles).
    """
    n_tail = max(2, round(tail_s / sample_time_s))
    tail = theta_rad[-n_tail:]
    p2p = float(np.ptp(tail))
    rev = reversals(omega_rad_s[-n_tail:])
    moving = omega_rad_s != 0.0
    restarts = int(np.count_nonzero(np.diff(moving.astype(np.int8)) == 1))
    limit = (not diverged) and rev >= min_reversals and p2p >= resolution_rad * (1 - 1e-9)
    return MotionSummary(
        final_angle_deg=float(np.rad2deg(theta_rad[-1])),
        tail_peak_to_peak_deg=float(np.rad2deg(p2p)),
        max_abs_angle_deg=float(np.rad2deg(np.max(np.abs(theta_rad)))),
        tail_reversals=rev,
        restarts=restarts,
        diverged=diverged,
        limit_cycle=bool(limit),
    )


def overshoot_deg(theta_rad: np.ndarray, release_rad: float) -> float:
    """Largest swing past the centre, opposite to the release side [deg]."""
    side = np.sign(release_rad)
    return float(max(0.0, np.rad2deg(np.max(-side * theta_rad))))


def remaining_angle_deg(theta_rad: np.ndarray) -> float:
    """Absolute angle at the end of the release [deg]."""
    return float(abs(np.rad2deg(theta_rad[-1])))
