"""Property tests (Hypothesis) on the core.

The analysis, the sensor chain, the estimator and the scenario files.
"""

import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sbw_eval.stack.estimator import kalman_step
from sbw_eval.stack.passivity import analyze
from sbw_eval.stack.sensors import SensorParams, iir_lowpass, quantize
from sbw_eval.stack.steering_model import RenderingCoefficients
from sbw_eval.surfaces import SURFACES
from scenarios.schema import scenario_from_dict, scenario_to_toml

finite = st.floats(allow_nan=False, allow_infinity=False)
pos = st.floats(min_value=1e-4, max_value=50.0)
gammas = st.floats(min_value=0.0, max_value=0.98)
coeffs = st.builds(
    RenderingCoefficients,
    b_m=st.floats(min_value=0.0, max_value=1.0),
    f_m=st.floats(min_value=0.0, max_value=1.0),
    k_f=st.floats(min_value=0.0, max_value=10.0),
    k_m=st.floats(min_value=0.0, max_value=50.0),
)
periods = st.floats(min_value=1e-4, max_value=1e-2)


@given(coeffs, gammas, st.floats(min_value=0.0, max_value=20.0), periods)
def test_5_33a_margin_falls_as_the_rendered_stiffness_grows(c, gamma, extra_k, t):
    sensor = SensorParams(sample_time_s=t)
    stiffer = RenderingCoefficients(b_m=c.b_m, f_m=c.f_m, k_f=c.k_f, k_m=c.k_m + extra_k)
    a = analyze(c, gamma, sensor=sensor).margin_5_33a
    b = analyze(stiffer, gamma, sensor=sensor).margin_5_33a
    assert b <= a + 1e-15


@given(coeffs, gammas, periods, st.floats(min_value=1.0, max_value=10.0))
def test_5_33a_margin_falls_as_the_sample_time_grows(c, gamma, t, factor):
    a = analyze(c, gamma, sensor=SensorParams(sample_time_s=t)).margin_5_33a
    b = analyze(c, gamma, sensor=SensorParams(sample_time_s=min(t * factor, 1.0))).margin_5_33a
    assert b <= a + 1e-15


@given(
    coeffs,
    gammas,
    st.floats(min_value=1e-4, max_value=1e-2),
    st.floats(min_value=1.0, max_value=5.0),
)
def test_5_35_margin_falls_as_the_resolution_coarsens(c, gamma, delta, factor):
    a = analyze(c, gamma, sensor=SensorParams(resolution_rad=delta)).margin_5_35
    b = analyze(c, gamma, sensor=SensorParams(resolution_rad=delta * factor)).margin_5_35
    assert b <= a + 1e-12


@given(st.floats(min_value=-1e3, max_value=1e3), st.floats(min_value=1e-5, max_value=1.0))
def test_quantizer_error_is_at_most_half_a_step_and_idempotent(x, delta):
    q = quantize(x, delta)
    assert abs(q - x) <= 0.5 * delta * (1 + 1e-9) + 1e-12
    assert quantize(q, delta) == q


@given(st.lists(st.floats(min_value=-1e3, max_value=1e3), min_size=1, max_size=50), gammas)
def test_iir_output_stays_inside_the_input_range(xs, gamma):
    y = xs[0]
    for x in xs:
        y = iir_lowpass(y, x, gamma)
        assert min(xs) - 1e-9 <= y <= max(xs) + 1e-9


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(min_value=-1e3, max_value=1e3), min_size=4, max_size=4),
    st.floats(min_value=-1e4, max_value=1e4),
    st.floats(min_value=1e-8, max_value=1e2),
    st.integers(min_value=1, max_value=30),
)
@pytest.mark.slow
def test_estimator_never_returns_nan_for_finite_inputs(h, y, r, steps):
    x = np.zeros(4)
    p = np.eye(4)
    q = np.full(4, 1e-6)
    for _ in range(steps):
        x, p = kalman_step(x, p, np.array(h), y, q, r)
        assert np.isfinite(x).all() and np.isfinite(p).all()


segments = st.lists(
    st.builds(
        dict,
        length_m=st.floats(min_value=1.0, max_value=1e4),
        surface=st.sampled_from(sorted(SURFACES)),
    ),
    min_size=1,
    max_size=5,
)


@given(
    segments,
    st.floats(min_value=0.1, max_value=3600.0),
    st.integers(min_value=0, max_value=2**32 - 1),
    st.floats(min_value=10.0, max_value=200.0),
    st.sampled_from(["proposed", "proposed-no-update", "rack-force", "position-error"]),
    st.text(alphabet="abcdefghijklmnopqrstuvwxyz_-0123456789 ", min_size=1, max_size=30),
)
@pytest.mark.slow
def test_scenario_files_round_trip(segs, duration, seed, kph, controller, name):
    data = {
        "name": name,
        "env": "road",
        "duration_s": duration,
        "seed": seed,
        "controller": controller,
        "speed": {"kph": kph},
        "segments": segs,
    }
    s = scenario_from_dict(data)
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(s))) == s
