import math

import numpy as np
import pytest

from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.metrics.convergence import (
    band_half_width,
    bias,
    convergence_time_s,
    final_error,
    rmse,
    settled_convergence_time_s,
    settled_scores,
)

DT = 1e-3
TAU = 0.4  # s
X = 1.7  # true stiffness ratio


@pytest.fixture(scope="module")
def approach():
    """Estimate x·(1 + exp(−t/τ)): enters the band b at t = τ·ln(1/b)."""
    t = np.arange(0.0, 5.0, DT)
    return t, X * (1.0 + np.exp(-t / TAU))


@pytest.mark.parametrize("band", [0.1, 0.05, 0.2])
def test_convergence_time_of_exponential(approach, band):
    t, est = approach
    got = convergence_time_s(t, est, X, band=band)
    assert got == pytest.approx(TAU * math.log(1.0 / band), abs=1e-6)


def test_convergence_time_is_measured_from_start(approach):
    t, est = approach
    got = convergence_time_s(t, est, X, band=0.1, start_s=0.5)
    assert got == pytest.approx(TAU * math.log(10.0) - 0.5, abs=1e-6)
    # already inside at start_s
    assert convergence_time_s(t, est, X, band=0.1, start_s=2.0) == pytest.approx(0.0)


def test_convergence_time_with_per_sample_truth(approach):
    t, _ = approach
    truth = X + 0.1 * t  # drifting truth, estimate tracks it with a decaying error
    est = truth * (1.0 + np.exp(-t / TAU))
    got = convergence_time_s(t, est, truth, band=0.1)
    assert got == pytest.approx(TAU * math.log(10.0), abs=1e-6)


def test_convergence_requires_staying_in_band(approach):
    t, est = approach
    est = est.copy()
    late = (t > 2.0) & (t < 2.5)
    est[late] = 3.0 * X  # leaves the band and comes back
    got = convergence_time_s(t, est, X, band=0.1)
    assert got is not None
    assert got == pytest.approx(2.5, abs=2 * DT)


def test_never_converging_returns_none(approach):
    t, _ = approach
    est = X * (1.5 + 0.1 * np.sin(t))
    assert convergence_time_s(t, est, X, band=0.1) is None


def test_nan_truth_is_skipped(approach):
    t, est = approach
    truth = np.full(t.size, X)
    truth[t < 1.5] = np.nan  # truth unknown until 1.5 s, estimate inside by then
    assert convergence_time_s(t, est, truth, band=0.1) == pytest.approx(1.5, abs=DT)
    # an outside estimate where the truth is unknown does not count
    est2 = est.copy()
    est2[(t > 3.0) & (t < 3.2)] = 10.0
    truth2 = np.full(t.size, X)
    truth2[(t > 3.0) & (t < 3.2)] = np.nan
    assert convergence_time_s(t, est2, truth2, band=0.1) == pytest.approx(
        TAU * math.log(10.0), abs=1e-6
    )


def test_error_statistics(approach):
    t, _ = approach
    err = np.where(t < 1.0, 1.0, 0.2 * np.sign(np.sin(2 * math.pi * t + 0.1)))
    est = X + err
    assert final_error(t, est, X) == pytest.approx(err[-1])
    assert bias(t, est, X) == pytest.approx(float(np.mean(err)))
    assert rmse(t, est, X) == pytest.approx(float(np.sqrt(np.mean(err**2))))
    assert rmse(t, est, X, start_s=1.0) == pytest.approx(0.2)
    assert bias(t, X + 0.3 * np.ones_like(t), X, start_s=2.0) == pytest.approx(0.3)


def test_final_error_uses_last_known_truth(approach):
    t, est = approach
    truth = np.full(t.size, X)
    truth[-10:] = np.nan
    assert final_error(t, est, truth) == pytest.approx(est[-11] - X)


def test_no_known_truth_raises(approach):
    t, est = approach
    nan = np.full(t.size, np.nan)
    for fn in (rmse, bias, final_error, convergence_time_s):
        with pytest.raises(SimulationError, match="known"):
            fn(t, est, nan)


# ----------------------------------------------------------------- bad inputs


def test_length_mismatch_names_argument(approach):
    t, est = approach
    with pytest.raises(ParameterError, match="estimate"):
        rmse(t, est[:-1], X)
    with pytest.raises(ParameterError, match="truth"):
        bias(t, est, np.full(t.size - 1, X))
    with pytest.raises(ParameterError, match="estimate"):
        convergence_time_s(t, est[:-1], X)


def test_nan_names_argument(approach):
    t, est = approach
    bad = est.copy()
    bad[7] = np.nan
    with pytest.raises(ParameterError, match="estimate"):
        rmse(t, bad, X)
    bad_t = t.copy()
    bad_t[7] = np.nan
    with pytest.raises(ParameterError, match="time_s"):
        final_error(bad_t, est, X)
    with pytest.raises(ParameterError, match="truth"):
        bias(t, est, np.inf)


def test_bad_time_band_and_start(approach):
    t, est = approach
    with pytest.raises(ParameterError, match="time_s"):
        rmse(t[::-1], est, X)
    with pytest.raises(ParameterError, match="time_s"):
        rmse([], [], X)
    with pytest.raises(ParameterError, match="band"):
        convergence_time_s(t, est, X, band=0.0)
    with pytest.raises(ParameterError, match="start_s"):
        convergence_time_s(t, est, X, start_s=100.0)
    with pytest.raises(ParameterError, match="start_s"):
        rmse(t, est, X, start_s=float("nan"))


# --- band floor and settled truth ------------------------------------------------------


def test_band_half_width_has_an_absolute_floor():
    assert band_half_width(1.0) == pytest.approx(0.1)
    assert band_half_width(0.03) == pytest.approx(0.02)
    assert band_half_width(np.array([-0.5, 0.0])) == pytest.approx([0.05, 0.02])


def test_absolute_band_accepts_small_errors_on_a_near_zero_truth():
    t = np.arange(100) * 0.01
    est = np.full(100, 0.045)  # truth 0.03: 50 % off, but 0.015 in the ratio
    assert convergence_time_s(t, est, 0.03, band=0.1) is None
    assert convergence_time_s(t, est, 0.03, band=0.1, abs_band=0.02) == 0.0


def test_settled_convergence_ignores_the_windowed_truth_delay():
    # a windowed truth unknown for the first 3.33 s, then 0.8; estimate 0.8(1 + e^(−t/0.5))
    t = np.arange(1, 2001) * 0.005
    truth = np.where(t >= 10 / 3, 0.8, np.nan)
    est = 0.8 * (1 + np.exp(-t / 0.5))
    windowed = convergence_time_s(t, est, truth, band=0.1, start_s=0.0)
    settled = settled_convergence_time_s(t, est, truth, start_s=0.0)
    assert windowed == pytest.approx(t[t >= 10 / 3][0])  # the window, not the estimator
    assert settled == pytest.approx(0.5 * math.log(10.0), abs=1e-3)


def test_settled_convergence_from_a_step():
    t = np.arange(1, 2001) * 0.01
    est = np.where(t < 10.0, 1.0, 0.5 * (1 + np.exp(-(t - 10.0) / 0.3)))
    got = settled_convergence_time_s(t, est, 0.5, start_s=10.0)
    assert got == pytest.approx(0.3 * math.log(10.0), abs=2e-3)
    assert settled_convergence_time_s(t, est, np.nan, start_s=10.0, settled_truth=0.5) == got


def test_settled_truth_must_be_finite():
    with pytest.raises(ParameterError, match="settled_truth"):
        settled_convergence_time_s([0.0, 1.0], [1.0, 1.0], 1.0, settled_truth=math.inf)


@pytest.mark.parametrize("case", range(40))
def test_the_settled_scores_are_the_four_functions_bit_for_bit(case):
    """One validation, the values of settled_convergence_time_s, rmse, bias and final_error."""
    rng = np.random.default_rng(case)
    n = int(rng.integers(1, 300))
    t = np.cumsum(rng.uniform(0.01, 0.05, n))
    truth = float(rng.choice([0.0, 0.01, rng.uniform(-0.5, 2.5)]))
    est = truth + rng.standard_normal(n) * rng.choice([1e-3, 0.05, 0.5]) * np.exp(-t)
    start = float(t[0] - rng.uniform(0.0, 0.1)) if case % 3 else float(t[min(n - 1, n // 2)])
    got = settled_scores(t, est, truth, start)
    assert got.convergence_time_s == settled_convergence_time_s(t, est, truth, start, truth)
    for name, fn in (("rmse", rmse), ("bias", bias), ("final_error", final_error)):
        want = fn(t, est, truth, start)
        assert np.float64(getattr(got, name)).tobytes() == np.float64(want).tobytes(), name


def test_the_settled_scores_reject_what_the_four_functions_reject():
    t = np.arange(1.0, 6.0)
    with pytest.raises(ParameterError, match="settled_truth"):
        settled_scores(t, np.ones(5), math.nan)
    with pytest.raises(ParameterError, match="start_s"):
        settled_scores(t, np.ones(5), 1.0, start_s=9.0)
    with pytest.raises(ParameterError, match="estimate"):
        settled_scores(t, np.array([1.0, np.nan, 1.0, 1.0, 1.0]), 1.0)
