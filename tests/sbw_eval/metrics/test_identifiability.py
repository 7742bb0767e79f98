"""Identifiability and settled truth of a stretch, on analytic rack signals."""

import math

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.metrics.identifiability import (
    EXCITATION_CHUNK,
    MIN_EXCITATION_RAD,
    SegmentTruth,
    excitation_rad,
    segment_truth,
)
from sbw_eval.stack.truth import DEFAULT_SIGN_DEADBAND_RAD_S, deadband_sign

DT = 1e-3
KBAR = 40.0


def weave(amp_rad: float, ratio: float, duration_s: float = 6.0, hz: float = 0.5,
          offset_rad: float = 0.0):  # fmt: skip
    t = np.arange(round(duration_s / DT)) * DT
    w = 2 * math.pi * hz
    theta = offset_rad + amp_rad * np.sin(w * t)
    omega = amp_rad * w * np.cos(w * t)
    sgn = deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S)
    load = ratio * KBAR * theta + 0.4 * omega + 1.5 * sgn
    return load, theta, omega, np.full(t.size, KBAR)


def test_weave_is_identifiable_and_fits_the_ratio():
    fit = segment_truth(*weave(0.05, 0.62), sample_time_s=DT)
    assert fit.identifiable
    assert fit.stiffness_ratio == pytest.approx(0.62, rel=1e-9)
    assert fit.excitation_rad == pytest.approx(0.05 / math.sqrt(2), rel=1e-3)
    assert fit.duration_s == pytest.approx(6.0)


def test_excitation_threshold_decides():
    amp = MIN_EXCITATION_RAD * math.sqrt(2)
    assert segment_truth(*weave(1.05 * amp, 1.0), sample_time_s=DT).identifiable
    below = segment_truth(*weave(0.95 * amp, 1.0), sample_time_s=DT)
    assert not below.identifiable and math.isnan(below.stiffness_ratio)


def test_a_still_rack_is_not_identifiable():
    # a steady corner or a wheel at rest: static friction holds the rack, whatever the stiffness
    n = 3000
    theta = np.full(n, 0.03)
    fit = segment_truth(0.9 * KBAR * theta, theta, np.zeros(n), np.full(n, KBAR), sample_time_s=DT)
    assert not fit.identifiable and fit.excitation_rad == pytest.approx(0.0, abs=1e-12)
    # the same weave about a steady offset is: only the movement counts
    fit = segment_truth(*weave(0.05, 0.8, offset_rad=0.03), sample_time_s=DT)
    assert fit.identifiable and fit.stiffness_ratio == pytest.approx(0.8, rel=1e-9)
    assert fit.excitation_rad == pytest.approx(0.05 / math.sqrt(2), rel=1e-3)


def test_friction_explains_a_slowly_drifting_rack():
    # the rack creeps one way: sgn(ω) is constant and so is nearly θ, the two collinear
    n = 3000
    theta = 0.02 + 1e-4 * np.arange(n) * DT
    omega = np.full(n, 1.0)
    exc = excitation_rad(theta, omega, np.full(n, KBAR))
    assert exc < 0.1 * MIN_EXCITATION_RAD


def test_short_and_non_finite_stretches_are_not_identifiable():
    load, theta, omega, kbar = weave(0.05, 1.0, duration_s=0.8)
    assert not segment_truth(load, theta, omega, kbar, sample_time_s=DT).identifiable
    load, theta, omega, kbar = weave(0.05, 1.0)
    theta[100] = np.nan
    fit = segment_truth(load, theta, omega, kbar, sample_time_s=DT)
    assert not fit.identifiable and math.isnan(fit.excitation_rad)


def test_zero_kbar_has_no_excitation():
    _, theta, omega, _ = weave(0.05, 1.0)
    assert excitation_rad(theta, omega, np.zeros(theta.size)) == 0.0


def test_bad_inputs_are_named():
    load, theta, omega, kbar = weave(0.05, 1.0)
    with pytest.raises(ParameterError, match="theta_r_rad"):
        segment_truth(load, theta[:-1], omega, kbar, sample_time_s=DT)
    with pytest.raises(ParameterError, match="sample_time_s"):
        segment_truth(load, theta, omega, kbar, sample_time_s=0.0)
    with pytest.raises(ParameterError, match="stiffness_ratio"):
        SegmentTruth(
            identifiable=True, excitation_rad=0.1, duration_s=1.0, stiffness_ratio=math.nan
        )


def test_settled_truth_is_the_final_window():
    # the ratio changes inside the stretch (a curve, then a straight): the end's value counts
    load, theta, omega, kbar = weave(0.05, 0.6, duration_s=10.0)
    t = np.arange(theta.size) * DT
    ratio = np.where(t < 5.0, 0.6, 0.9)
    sgn = deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S)
    load = ratio * KBAR * theta + 0.4 * omega + 1.5 * sgn
    fit = segment_truth(load, theta, omega, kbar, sample_time_s=DT)
    assert fit.identifiable and fit.stiffness_ratio == pytest.approx(0.9, rel=1e-9)
    whole = segment_truth(load, theta, omega, kbar, sample_time_s=DT, settle_window_s=20.0)
    assert 0.6 < whole.stiffness_ratio < 0.9


def test_a_stretch_that_ends_unexcited_has_no_settled_truth():
    load, theta, omega, kbar = weave(0.05, 1.0, duration_s=10.0)
    quiet = slice(6000, None)  # the last 4 s hold still at the centre
    theta[quiet], omega[quiet], load[quiet] = 0.0, 0.0, 0.0
    fit = segment_truth(load, theta, omega, kbar, sample_time_s=DT)
    assert fit.excitation_rad > MIN_EXCITATION_RAD and not fit.identifiable


def test_a_fit_outside_the_physical_range_is_no_truth():
    # a load the regression does not describe (here 3.3 times the nominal stiffness)
    fit = segment_truth(*weave(0.05, 3.3), sample_time_s=DT)
    assert not fit.identifiable and math.isnan(fit.stiffness_ratio)
    # a sliding tyre's ratio of zero, within the band's floor below it, still is one
    fit = segment_truth(*weave(0.05, -0.01), sample_time_s=DT)
    assert fit.identifiable and fit.stiffness_ratio == pytest.approx(-0.01)


def _excitation_whole(theta, omega, kbar, deadband=DEFAULT_SIGN_DEADBAND_RAD_S):
    """The excitation from one least-squares solve of the whole ``n × 3`` matrix."""
    others = np.column_stack([np.ones(theta.size), omega, deadband_sign(omega, deadband)])
    col = kbar * theta
    coef, *_ = np.linalg.lstsq(others, col, rcond=None)
    resid = col - others @ coef
    return math.sqrt(float(np.mean(resid * resid)) / float(np.mean(kbar * kbar)))


@pytest.mark.parametrize("offset_rad", [0.0, 0.05])
def test_piecewise_excitation_equals_the_whole_solve(offset_rad):
    n = 3 * EXCITATION_CHUNK + 1234  # several pieces and a ragged last one
    t = np.arange(n) * DT
    rng = np.random.default_rng(5)
    theta = offset_rad + 0.01 * np.sin(2 * math.pi * 0.4 * t) + 1e-4 * rng.normal(size=n)
    omega = np.gradient(theta, DT)
    kbar = KBAR * (1.0 + 0.1 * np.sin(2 * math.pi * 0.01 * t))
    got = excitation_rad(theta, omega, kbar)
    assert got == pytest.approx(_excitation_whole(theta, omega, kbar), rel=1e-12)


def test_piecewise_excitation_of_a_still_rack_with_an_offset():
    n = 2 * EXCITATION_CHUNK + 10  # ω ≡ 0: a rank-deficient regression
    theta = np.full(n, 0.02)
    theta[::7] += 1e-3
    got = excitation_rad(theta, np.zeros(n), np.full(n, KBAR))
    assert got == pytest.approx(_excitation_whole(theta, np.zeros(n), np.full(n, KBAR)), rel=1e-12)
