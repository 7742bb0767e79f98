import numpy as np
import pytest
from scipy import signal

from sbw_eval.errors import ParameterError
from sbw_eval.stack.sensors import (
    DEG,
    SensorParams,
    fd_velocity,
    iir_lowpass,
    quantize,
    velocity_estimate_response,
)


def test_quantizer_levels_round_to_nearest_multiple():
    delta = 0.1 * DEG
    x = np.linspace(-0.5, 0.5, 10001)
    q = np.array([quantize(v, delta) for v in x])
    levels = q / delta
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-9)
    assert np.max(np.abs(q - x)) <= delta / 2 + 1e-15
    assert quantize(0.49 * delta, delta) == 0.0
    assert quantize(0.51 * delta, delta) == pytest.approx(delta)
    assert quantize(-0.51 * delta, delta) == pytest.approx(-delta)
    # idempotent
    assert all(quantize(v, delta) == v for v in q[::97])


def test_fd_velocity_is_backward_difference():
    assert fd_velocity(0.3, 0.1, 0.01) == pytest.approx(20.0)


def test_iir_matches_scipy_lfilter():
    rng = np.random.default_rng(3)
    x = rng.normal(size=500)
    gamma = 0.93
    y = np.empty_like(x)
    prev = 0.0
    for k, v in enumerate(x):
        prev = iir_lowpass(prev, v, gamma)
        y[k] = prev
    np.testing.assert_allclose(y, signal.lfilter([1 - gamma], [1, -gamma], x), rtol=1e-12)


@pytest.mark.parametrize("freq_hz", [0.5, 5.0, 40.0])
def test_velocity_estimate_response_matches_time_domain_and_freqz(freq_hz):
    # an unquantized sampled sine through FD + IIR; steady state amplitude and phase
    # relative to the true velocity must equal D(jw)
    gamma, t_s = 0.9, 1e-3
    n = int(20 / freq_hz / t_s) + 4000
    t = np.arange(n) * t_s
    w = 2 * np.pi * freq_hz
    theta = np.sin(w * t)
    est = signal.lfilter([1 - gamma], [1, -gamma], np.diff(theta, prepend=0.0) / t_s)
    d = velocity_estimate_response(np.array([freq_hz]), gamma, t_s)[0]
    model = np.real(d * w * np.exp(1j * w * t))  # D times the true velocity w cos(wt)
    tail = slice(n - 1000, n)
    np.testing.assert_allclose(est[tail], model[tail], atol=1e-6 * w)
    _, h = signal.freqz([1 - gamma, -(1 - gamma)], [1, -gamma], worN=[w * t_s])
    assert d == pytest.approx(h[0] / t_s / (1j * w))
    assert abs(velocity_estimate_response(np.array([1e-3]), gamma, t_s)[0] - 1) < 1e-3


@pytest.mark.parametrize(
    "kwargs",
    [
        {"resolution_rad": 0.0},
        {"resolution_rad": -1e-3},
        {"sample_time_s": 0.0},
        {"iir_gamma": 1.0},
        {"iir_gamma": -0.1},
        {"iir_gamma": float("nan")},
    ],
)
def test_bad_sensor_parameters_name_the_field(kwargs):
    with pytest.raises(ParameterError, match=next(iter(kwargs))):
        SensorParams(**kwargs)
