"""Motion and return-test indices (sbw_eval.metrics.motion) on signals with known answers."""

import numpy as np
import pytest

from sbw_eval.metrics.motion import (
    overshoot_deg,
    remaining_angle_deg,
    reversals,
    summarize_motion,
)


def test_overshoot_is_the_swing_past_centre_opposite_the_release() -> None:
    theta = np.deg2rad(np.array([30.0, 10.0, -4.0, -7.5, -2.0, 0.5]))
    assert overshoot_deg(theta, np.deg2rad(30.0)) == pytest.approx(7.5)
    # released from the other side, the same history never crosses past the centre by more than 30
    assert overshoot_deg(-theta, np.deg2rad(-30.0)) == pytest.approx(7.5)
    assert overshoot_deg(np.deg2rad(np.array([20.0, 5.0, 1.0])), np.deg2rad(20.0)) == 0.0


def test_remaining_angle_is_the_last_absolute_angle() -> None:
    assert remaining_angle_deg(np.deg2rad(np.array([10.0, -3.0]))) == pytest.approx(3.0)


def test_reversals_ignore_standstill() -> None:
    assert reversals(np.array([1.0, 0.0, 0.0, -1.0, 0.0, 2.0, 3.0])) == 2
    assert reversals(np.array([0.0, 0.0])) == 0


def test_sine_tail_is_a_limit_cycle_and_a_decay_is_not() -> None:
    t = np.arange(0.0, 4.0, 1e-3)
    amp = np.deg2rad(1.0)
    theta = amp * np.sin(2 * np.pi * 2.0 * t)  # 2 Hz: 8 reversals in a 2 s tail
    omega = np.gradient(theta, t)
    s = summarize_motion(
        theta, omega, sample_time_s=1e-3, resolution_rad=np.deg2rad(0.1), diverged=False
    )
    assert s.limit_cycle and s.tail_reversals == 8
    assert s.tail_peak_to_peak_deg == pytest.approx(2.0, rel=1e-3)
    decay = np.deg2rad(10.0) * np.exp(-t / 0.2)
    d = summarize_motion(
        decay,
        np.gradient(decay, t),
        sample_time_s=1e-3,
        resolution_rad=np.deg2rad(0.1),
        diverged=False,
    )
    assert not d.limit_cycle and d.tail_reversals == 0
    assert d.max_abs_angle_deg == pytest.approx(10.0)
    # a diverged run is never called a limit cycle
    assert not summarize_motion(
        theta, omega, sample_time_s=1e-3, resolution_rad=np.deg2rad(0.1), diverged=True
    ).limit_cycle
