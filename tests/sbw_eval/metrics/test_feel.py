import math

import numpy as np
import pytest

from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.metrics.feel import (
    STANDARD_GRAVITY_MPS2,
    Hysteresis,
    TransitionMetrics,
    band_rms,
    hf_torque_rms_nm,
    highpass_rms,
    hysteresis,
    steering_sensitivity_g_per_100deg,
    torque_at_zero_angle_nm,
    torque_gradient_nm_per_deg,
    transition_metrics,
)

DT = 1e-3
K = 0.1  # N·m/deg
F = 0.5  # N·m
A_DEG = 10.0
FREQ = 0.5  # Hz


@pytest.fixture(scope="module")
def weave():
    """T = k·θ_deg + F·sign(θ̇) on a 3-cycle sine weave."""
    t = np.arange(0.0, 3.0 / FREQ, DT)
    phase = 2 * math.pi * FREQ * t + 0.3
    angle = np.deg2rad(A_DEG) * np.sin(phase)
    rate = np.deg2rad(A_DEG) * 2 * math.pi * FREQ * np.cos(phase)
    torque = K * np.rad2deg(angle) + F * np.sign(rate)
    return t, angle, rate, torque


def test_torque_at_zero_angle_is_friction(weave):
    _, angle, _, torque = weave
    assert torque_at_zero_angle_nm(angle, torque) == pytest.approx(F, rel=1e-9)


def test_torque_at_zero_angle_needs_two_crossings():
    angle = np.linspace(-0.1, 0.1, 50)
    with pytest.raises(SimulationError, match="2 zero crossings"):
        torque_at_zero_angle_nm(angle, np.ones_like(angle))


def test_torque_gradient_is_stiffness(weave):
    _, angle, rate, torque = weave
    assert torque_gradient_nm_per_deg(angle, torque, rate, 5.0) == pytest.approx(K, rel=1e-9)


def test_torque_gradient_with_offset_and_one_way_motion():
    angle = np.deg2rad(np.linspace(-4.0, 4.0, 101))
    torque = 0.2 * np.rad2deg(angle) + 0.3 + 0.1  # offset and constant friction
    rate = np.ones_like(angle)
    assert torque_gradient_nm_per_deg(angle, torque, rate, 10.0) == pytest.approx(0.2)


def test_hysteresis_of_coulomb_loop(weave):
    _, angle, _, torque = weave
    h = hysteresis(angle, torque)
    assert isinstance(h, Hysteresis)
    assert h.loop_area_nm_deg == pytest.approx(4 * F * A_DEG, rel=1e-4)
    assert h.torque_width_nm == pytest.approx(2 * F, rel=1e-9)
    assert h.angle_width_deg == pytest.approx(2 * F / K, rel=1e-9)


def test_hysteresis_is_frozen(weave):
    _, angle, _, torque = weave
    h = hysteresis(angle, torque)
    with pytest.raises(AttributeError):
        h.loop_area_nm_deg = 0.0  # type: ignore[misc]


def test_hysteresis_of_elastic_loop_is_zero():
    t = np.arange(0.0, 4.0, DT)
    angle = np.deg2rad(A_DEG) * np.sin(2 * math.pi * FREQ * t + 0.3)
    torque = K * np.rad2deg(angle) + 0.05  # offset: torque crosses zero near -0.5 deg
    h = hysteresis(angle, torque)
    assert h.loop_area_nm_deg == pytest.approx(0.0, abs=1e-9)
    assert h.torque_width_nm == pytest.approx(0.0, abs=1e-9)
    assert h.angle_width_deg == pytest.approx(0.0, abs=1e-9)


def test_hysteresis_needs_a_full_cycle():
    t = np.arange(0.0, 1.2, DT)  # a bit more than half a cycle at 0.5 Hz
    angle = np.sin(2 * math.pi * FREQ * t + 0.3)
    with pytest.raises(SimulationError, match="full weave cycle"):
        hysteresis(angle, angle)


def test_steering_sensitivity_is_linear_gain():
    angle = np.deg2rad(np.linspace(-20.0, 20.0, 401))
    gain = 0.3  # g per 100 deg
    acc = gain / 100.0 * np.rad2deg(angle) * STANDARD_GRAVITY_MPS2 + 0.05
    assert steering_sensitivity_g_per_100deg(angle, acc) == pytest.approx(gain)
    # saturating beyond 10 deg: the window keeps the linear part only
    sat = np.clip(acc, -0.3 / 10 * STANDARD_GRAVITY_MPS2, 0.3 / 10 * STANDARD_GRAVITY_MPS2)
    assert steering_sensitivity_g_per_100deg(angle, sat, window_deg=8.0) == pytest.approx(gain)
    assert steering_sensitivity_g_per_100deg(angle, sat) < gain


def test_band_rms_of_in_band_sine():
    t = np.arange(0.0, 2.0, DT)
    a = 0.7
    x = a * np.sin(2 * math.pi * 20.0 * t)
    assert band_rms(x, DT) == pytest.approx(a / math.sqrt(2), rel=0.02)
    assert hf_torque_rms_nm(x, DT) == band_rms(x, DT, (5.0, 50.0))


def test_highpass_rms_passes_above_and_rejects_below_its_corner():
    t = np.arange(0.0, 2.0, DT)
    a = 0.7
    assert highpass_rms(a * np.sin(2 * math.pi * 200.0 * t), DT, 50.0) == pytest.approx(
        a / math.sqrt(2), rel=0.02
    )
    assert highpass_rms(a * np.sin(2 * math.pi * 5.0 * t), DT, 50.0) < 0.01 * a
    for bad in (0.0, 500.0, float("nan")):
        with pytest.raises(ParameterError, match="low_hz"):
            highpass_rms(np.zeros(1000), DT, bad)


def test_band_rms_rejects_out_of_band_sine():
    t = np.arange(0.0, 4.0, DT)
    x = 0.7 * np.sin(2 * math.pi * 1.0 * t)
    assert band_rms(x, DT) < 0.01 * 0.7


@pytest.mark.parametrize("band", [(0.0, 50.0), (5.0, 500.0), (50.0, 5.0), (5.0,), "ab"])
def test_band_rms_bad_band(band):
    with pytest.raises(ParameterError, match="band_hz"):
        band_rms(np.zeros(1000), DT, band)


def test_band_rms_too_short_and_bad_dt():
    with pytest.raises(ParameterError, match="signal"):
        band_rms(np.zeros(10), DT)
    with pytest.raises(ParameterError, match="sample_time_s"):
        band_rms(np.zeros(1000), 0.0)
    with pytest.raises(ParameterError, match="signal"):
        band_rms(np.full(1000, np.nan), DT)


def _ramp(direction=1.0):
    t = np.arange(0.0, 2.0 + DT / 2, DT)
    angle_deg = 10.0 * t  # 10 deg/s, 0 → 20 deg
    torque = K * np.clip(angle_deg - 2.0, 0.0, None)  # 2 deg deadband
    return t, direction * np.deg2rad(angle_deg), direction * torque


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_transition_ramp(direction):
    m = transition_metrics(*_ramp(direction))
    assert isinstance(m, TransitionMetrics)
    assert m.ramp_rate_dps == pytest.approx(10.0)
    # final torque 1.8 N·m; 10 % of it is reached at 2 + 0.18 / 0.1 deg
    assert m.torque_deadband_deg == pytest.approx(3.8, abs=1e-9)
    assert m.torque_at_5deg_nm == pytest.approx(K * 3.0)
    assert m.torque_at_10deg_nm == pytest.approx(K * 8.0)
    assert m.gradient_5_to_10deg_nm_per_deg == pytest.approx(K)


def test_transition_ramp_too_short():
    t, angle, torque = _ramp()
    keep = np.rad2deg(angle) < 8.0
    with pytest.raises(SimulationError, match="10 deg"):
        transition_metrics(t[keep], angle[keep], torque[keep])


def test_transition_bad_time():
    t, angle, torque = _ramp()
    t = t.copy()
    t[5] = t[4]
    with pytest.raises(ParameterError, match="time_s"):
        transition_metrics(t, angle, torque)


# ----------------------------------------------------------------- bad inputs


def test_length_mismatch_names_argument(weave):
    _, angle, rate, torque = weave
    with pytest.raises(ParameterError, match="torque_nm"):
        torque_at_zero_angle_nm(angle, torque[:-1])
    with pytest.raises(ParameterError, match="rate_rad_s"):
        torque_gradient_nm_per_deg(angle, torque, rate[:-1], 5.0)
    with pytest.raises(ParameterError, match="torque_nm"):
        hysteresis(angle, torque[:-1])
    with pytest.raises(ParameterError, match="lateral_acc_mps2"):
        steering_sensitivity_g_per_100deg(angle, torque[:-1])
    with pytest.raises(ParameterError, match="angle_rad"):
        transition_metrics(np.arange(5.0), np.zeros(4), np.zeros(5))


def test_nan_names_argument(weave):
    _, angle, rate, torque = weave
    bad = angle.copy()
    bad[3] = np.nan
    with pytest.raises(ParameterError, match="angle_rad"):
        torque_at_zero_angle_nm(bad, torque)
    with pytest.raises(ParameterError, match="angle_rad"):
        hysteresis(bad, torque)
    bad_t = torque.copy()
    bad_t[3] = np.inf
    with pytest.raises(ParameterError, match="torque_nm"):
        torque_gradient_nm_per_deg(angle, bad_t, rate, 5.0)


def test_too_short_names_argument():
    with pytest.raises(ParameterError, match="angle_rad"):
        torque_at_zero_angle_nm([0.1], [1.0])
    with pytest.raises(ParameterError, match="time_s"):
        transition_metrics([0.0, 1.0], [0.0, 0.1], [0.0, 1.0])


def test_empty_window_names_argument(weave):
    _, angle, rate, torque = weave
    shifted = angle + np.deg2rad(30.0)  # never within ±5 deg
    with pytest.raises(ParameterError, match="window_deg"):
        torque_gradient_nm_per_deg(shifted, torque, rate, 5.0)
    with pytest.raises(ParameterError, match="window_deg"):
        steering_sensitivity_g_per_100deg(shifted, torque, window_deg=5.0)
    with pytest.raises(ParameterError, match="window_deg"):
        torque_gradient_nm_per_deg(angle, torque, rate, -1.0)


@pytest.mark.parametrize("n", [2, 31, 1000, 4321])
def test_the_zero_phase_filter_is_sosfiltfilt_with_its_initial_conditions_given(n):
    """The same array as ``scipy.signal.sosfiltfilt``, bit for bit, with ``zi`` solved once."""
    from scipy import signal as sps

    from sbw_eval.metrics import feel
    from sbw_eval.metrics.segments import _feel_filter

    x = np.random.default_rng(n).standard_normal(n).cumsum()
    designs = (
        _feel_filter(0.001)[0].copy(),
        feel._bandpass(5.0, 50.0, 1000.0).copy(),
        sps.butter(4, 30.0, btype="highpass", fs=1000.0, output="sos"),
    )
    for sos in designs:
        zi = sps.sosfilt_zi(sos)
        for pad in sorted({0, 1, n - 1, min(n - 1, 27), min(n - 1, 600)}):
            want = sps.sosfiltfilt(sos, x, padlen=pad)
            got = feel.zero_phase_filter(sos, zi, x, pad)
            np.testing.assert_array_equal(got, want, strict=True)
            assert got.tobytes() == want.tobytes()  # bit for bit, signed zeros included
        strided = x[::3]  # a view, as a column of the samples is
        pad = min(strided.size - 1, 5)
        np.testing.assert_array_equal(
            feel.zero_phase_filter(sos, zi, strided, pad), sps.sosfiltfilt(sos, strided, padlen=pad)
        )
    assert feel._bandpass_zi(5.0, 50.0, 1000.0).flags.writeable is False


_INTERPRETED_FILTER = """
import numpy as np
from scipy import signal as sps
from sbw_eval.metrics import feel
rng = np.random.default_rng(7)
for order, band, kind in ((4, 5.0, "lowpass"), (4, [5.0, 50.0], "bandpass"), (3, 80.0, "highpass")):
    sos = sps.butter(order, band, btype=kind, fs=1000.0, output="sos")
    x = rng.standard_normal(777).cumsum()
    got = feel.zero_phase_filter(sos, sps.sosfilt_zi(sos), x, 40)
    assert got.tobytes() == sps.sosfiltfilt(sos, x, padlen=40).tobytes(), kind
"""


@pytest.mark.slow
def test_the_zero_phase_filter_interpreted_is_sosfiltfilt_too():
    """With ``NUMBA_DISABLE_JIT=1`` the filter's loop runs as Python: the same bits."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    subprocess.run([sys.executable, "-c", _INTERPRETED_FILTER], check=True, env=env)
