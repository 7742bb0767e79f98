import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.estimator import EstimatorParams
from sbw_eval.stack.lateral_load import LateralLoadModel
from sbw_eval.stack.truth import (
    DEFAULT_SIGN_DEADBAND_RAD_S,
    DEFAULT_WINDOW_S,
    deadband_sign,
    half_cycle_window_s,
    windowed_stiffness_ratio,
)

MODEL = LateralLoadModel.from_vehicle()
DT = 1e-3
FREQ = 0.3
DAMPING = 0.4  # N·m·s/rad
FRICTION = 1.5  # N·m


def weave(duration_s: float = 20.0, amplitude_rad: float = 1.4):
    """Sine weave in rack steer: time, angle, velocity."""
    t = np.arange(round(duration_s / DT)) * DT
    w = 2 * np.pi * FREQ
    return t, amplitude_rad * np.sin(w * t), amplitude_rad * w * np.cos(w * t)


def load(ratio, kbar, theta, omega):
    """Exact regression model: Δ K̄ θ + b ω + F sgn(ω)."""
    sgn = deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S)
    return ratio * kbar * theta + DAMPING * omega + FRICTION * sgn


def test_constant_ratio_recovered_after_first_window():
    t, theta, omega = weave()
    kbar = MODEL.stiffness_nm_per_rad(35 / 3.6)
    out = windowed_stiffness_ratio(t, load(0.7, kbar, theta, omega), theta, omega, kbar)
    assert out.shape == t.shape
    before = t < DEFAULT_WINDOW_S - 1e-9
    assert np.all(np.isnan(out[before]))
    assert np.all(np.isfinite(out[~before]))
    np.testing.assert_allclose(out[~before], 0.7, rtol=0, atol=1e-6)


def test_step_in_ratio():
    t, theta, omega = weave(30.0)
    kbar = MODEL.stiffness_nm_per_rad(35 / 3.6)
    window = 3.0
    ratio = np.where(t < 10.0, 1.0, 0.6)
    out = windowed_stiffness_ratio(
        t, load(ratio, kbar, theta, omega), theta, omega, kbar, window_s=window
    )
    pre = (t >= window) & (t < 10.0)
    # the rows' pre-filter (two sections at 5 Hz, 32 ms each) remembers the old ratio
    # for about 0.4 s beyond the window (its tail (1 + t/τ) e^(−t/τ) below 1e-4)
    post = t >= 10.0 + window + 0.4
    np.testing.assert_allclose(out[pre], 1.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(out[post], 0.6, rtol=0, atol=1e-6)
    mid = out[(t >= 10.0 - DT) & (t < 10.0 + window + 0.4)]
    assert np.all(np.isfinite(mid))
    # through the change the ratio moves between the two (not monotone: the pre-filter
    # mixes the rows of the two ratios with weights that are not the window's alone)
    assert np.all((mid >= 0.6 - 1e-3) & (mid <= 1.0 + 1e-6))
    assert mid[0] == pytest.approx(1.0, abs=1e-6) and mid[-1] == pytest.approx(0.6, abs=1e-3)


def test_tiny_amplitude_is_not_identifiable():
    t, theta, omega = weave(10.0, amplitude_rad=0.005)
    kbar = MODEL.stiffness_nm_per_rad(35 / 3.6)
    out = windowed_stiffness_ratio(t, load(0.7, kbar, theta, omega), theta, omega, kbar)
    assert np.all(np.isnan(out))
    # the same signal is identifiable once the threshold allows it (and the stick
    # band: the weave's rate, 0.0094 rad/s at most, is below its 0.01 rad/s)
    loose = windowed_stiffness_ratio(
        t,
        load(0.7, kbar, theta, omega),
        theta,
        omega,
        kbar,
        min_excitation_rad=0.0,
        stick_band_rad_s=0.0,
    )
    np.testing.assert_allclose(loose[t >= DEFAULT_WINDOW_S], 0.7, rtol=0, atol=1e-6)


def test_rack_at_rest_is_not_identifiable():
    t = np.arange(5000) * DT
    theta = np.full_like(t, 0.2)
    omega = np.zeros_like(t)
    out = windowed_stiffness_ratio(t, 0.7 * 100.0 * theta, theta, omega, 100.0)
    assert np.all(np.isnan(out))


def test_speed_varying_kbar():
    t, theta, omega = weave(20.0)
    speed = 20 / 3.6 + (60 / 3.6) * t / t[-1]
    kbar = MODEL.stiffness_nm_per_rad(speed)
    assert np.ptp(kbar) > 0.2 * np.max(kbar)
    out = windowed_stiffness_ratio(t, load(0.7, kbar, theta, omega), theta, omega, kbar)
    np.testing.assert_allclose(out[t >= DEFAULT_WINDOW_S], 0.7, rtol=0, atol=1e-6)
    # a constant K̄ (the one at 35 km/h) misreads the same load
    k35 = MODEL.stiffness_nm_per_rad(35 / 3.6)
    wrong = windowed_stiffness_ratio(t, load(0.7, kbar, theta, omega), theta, omega, k35)
    assert np.nanmax(np.abs(wrong - 0.7)) > 0.05


def test_scalar_and_array_kbar_agree():
    t, theta, omega = weave(8.0)
    y = load(0.8, 150.0, theta, omega)
    a = windowed_stiffness_ratio(t, y, theta, omega, 150.0)
    b = windowed_stiffness_ratio(t, y, theta, omega, np.full(t.size, 150.0))
    np.testing.assert_array_equal(a, b)


def test_default_deadband_is_the_estimators():
    assert EstimatorParams().sign_deadband_rad_s == DEFAULT_SIGN_DEADBAND_RAD_S
    np.testing.assert_array_equal(
        deadband_sign(np.array([-1.0, -1e-3, 0.0, 1e-3, 2e-3]), 1e-3), [-1, 0, 0, 0, 1]
    )


def test_half_cycle_window_fits_whole_half_periods():
    w = half_cycle_window_s(FREQ)
    halves = w * 2 * FREQ
    assert halves == pytest.approx(round(halves), abs=1e-12)
    assert round(halves) == 2
    assert w == pytest.approx(10.0 / 3.0)
    assert half_cycle_window_s(10.0, target_s=0.01) == pytest.approx(0.05)  # at least one
    assert half_cycle_window_s(1.0, target_s=0.75) == pytest.approx(1.0)  # tie → longer


def test_half_cycle_window_removes_ripple():
    # load with a term outside the regression: the misfit ripples unless the window
    # spans whole half-cycles
    t, theta, omega = weave(30.0)
    kbar = 150.0
    y = load(0.7, kbar, theta, omega) + 5.0 * np.sin(2 * np.pi * FREQ * t) ** 3
    ok = t >= 5.0
    plain = windowed_stiffness_ratio(t, y, theta, omega, kbar, window_s=3.0)
    aligned = windowed_stiffness_ratio(t, y, theta, omega, kbar, window_s=half_cycle_window_s(FREQ))
    assert np.ptp(aligned[ok]) < 0.2 * np.ptp(plain[ok])


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("rack_load_nm", {"rack_load_nm": np.zeros(9)}),
        ("theta_r_rad", {"theta_r_rad": np.zeros(11)}),
        ("omega_r_rad_s", {"omega_r_rad_s": np.zeros(9)}),
        ("kbar_nm_per_rad", {"kbar_nm_per_rad": np.ones(3)}),
        ("rack_load_nm", {"rack_load_nm": np.r_[np.zeros(9), np.nan]}),
        ("theta_r_rad", {"theta_r_rad": np.r_[np.inf, np.zeros(9)]}),
        ("time_s", {"time_s": np.r_[np.arange(5.0), np.nan, np.arange(6.0, 10.0)]}),
        ("kbar_nm_per_rad", {"kbar_nm_per_rad": np.nan}),
        ("kbar_nm_per_rad", {"kbar_nm_per_rad": -1.0}),
        ("time_s", {"time_s": np.r_[0.0, 1.0, 2.0, 1.5, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]}),
        ("time_s", {"time_s": np.r_[0.0, 1.0, 1.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]}),
        ("time_s", {"time_s": np.zeros((2, 5))}),
        ("time_s", {"time_s": [0.0]}),
        ("window_s", {"window_s": 0.0}),
        ("window_s", {"window_s": -1.0}),
        ("window_s", {"window_s": np.nan}),
        ("min_excitation_rad", {"min_excitation_rad": -0.1}),
        ("sign_deadband_rad_s", {"sign_deadband_rad_s": -1.0}),
    ],
)
def test_bad_input_names_the_argument(field, kwargs):
    args = {
        "time_s": np.arange(10.0),
        "rack_load_nm": np.zeros(10),
        "theta_r_rad": np.zeros(10),
        "omega_r_rad_s": np.zeros(10),
        "kbar_nm_per_rad": 1.0,
    }
    args.update(kwargs)
    with pytest.raises(ParameterError) as info:
        windowed_stiffness_ratio(**args)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("frequency_hz", {"frequency_hz": 0.0}),
        ("frequency_hz", {"frequency_hz": -0.3}),
        ("target_s", {"frequency_hz": 0.3, "target_s": 0.0}),
        ("target_s", {"frequency_hz": 0.3, "target_s": np.inf}),
    ],
)
def test_half_cycle_window_bad_input(field, kwargs):
    with pytest.raises(ParameterError) as info:
        half_cycle_window_s(**kwargs)
    assert info.value.field == field


def test_a_stuck_rack_adds_no_row():
    # The rack sticks for 0.3 s at each turning point of the weave; there its load is
    # balanced by a static friction, here a load that has saturated (held at its value
    # on arrival, the tyre at its limit).  The moving samples carry Δ = 0.7 exactly: the
    # truth reads it; with the stuck samples counted it reads the saturation too.
    t, theta, omega = weave(20.0, amplitude_rad=0.1)
    kbar = MODEL.stiffness_nm_per_rad(35 / 3.6)
    half = 0.5 / FREQ
    since = np.mod(t - 0.25 / FREQ, half)
    stuck = since < 0.3
    omega = np.where(stuck, 0.0, omega)
    y = load(0.7, kbar, theta, omega)
    y = np.where(stuck, 0.9 * y, y)
    out = windowed_stiffness_ratio(t, y, theta, omega, kbar, window_s=half_cycle_window_s(FREQ))
    late = t >= 5.0
    np.testing.assert_allclose(out[late], 0.7, rtol=0, atol=1e-6)
    counted = windowed_stiffness_ratio(
        t, y, theta, omega, kbar, window_s=half_cycle_window_s(FREQ), stick_band_rad_s=0.0
    )
    assert np.all(counted[late] < 0.7 - 0.01)


def test_the_truth_is_the_ratio_in_the_load_models_band():
    # A 55 Hz rack chatter (a rack loop that limit-cycles) on which the load answers
    # with another ratio (0.2) than on the weave (0.7).  Through the estimator's 5 Hz
    # pre-filter the truth is the weave's ratio; over the raw samples it mixes the two.
    t, theta, omega = weave(20.0, amplitude_rad=0.1)
    kbar = MODEL.stiffness_nm_per_rad(35 / 3.6)
    w_c = 2 * np.pi * 55.0
    theta_c = 0.02 * np.sin(w_c * t)
    y = (
        load(0.7, kbar, theta, omega)
        + 0.2 * kbar * theta_c
        + DAMPING * 0.02 * w_c * np.cos(w_c * t)
    )
    theta_all, omega_all = theta + theta_c, omega + 0.02 * w_c * np.cos(w_c * t)
    y = y - FRICTION * deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S)
    y = y + FRICTION * deadband_sign(omega_all, DEFAULT_SIGN_DEADBAND_RAD_S)
    window = half_cycle_window_s(FREQ)
    banded = windowed_stiffness_ratio(t, y, theta_all, omega_all, kbar, window_s=window)
    raw = windowed_stiffness_ratio(
        t, y, theta_all, omega_all, kbar, window_s=window, prefilter_hz=0.0
    )
    late = t >= 5.0
    np.testing.assert_allclose(banded[late], 0.7, rtol=0, atol=2e-3)
    np.testing.assert_allclose(raw[late], (0.7 * 0.1**2 + 0.2 * 0.02**2) / (0.1**2 + 0.02**2),
                               rtol=0, atol=2e-3)  # fmt: skip


@pytest.mark.parametrize("value", [-1.0, 101.0, float("nan")])
def test_bad_prefilter_corner_names_the_field(value):
    t, theta, omega = weave(5.0)
    with pytest.raises(ParameterError, match="prefilter_hz"):
        windowed_stiffness_ratio(t, theta, theta, omega, 100.0, prefilter_hz=value)


@pytest.mark.parametrize("value", [-0.1, float("nan")])
def test_bad_stick_band_names_the_field(value):
    t, theta, omega = weave(5.0)
    with pytest.raises(ParameterError, match="stick_band_rad_s"):
        windowed_stiffness_ratio(t, theta, theta, omega, 100.0, stick_band_rad_s=value)
