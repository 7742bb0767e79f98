from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from filterpy.kalman import KalmanFilter

from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.stack.estimator import (
    EXCITATION_THRESHOLD_RAD,
    INPUT_COLUMNS,
    TABLE1_SAMPLE_TIME_S,
    EstimatorParams,
    RoadEstimator,
    align_pole,
    align_series,
    align_step,
    band_series,
    band_step,
    estimate_offline,
    excitation_series,
    kalman_batch,
    kalman_step,
    prefilter_rows,
    rack_signals,
    regression,
    regression_rows,
    stick_band_of,
)
from sbw_eval.stack.lateral_load import LateralLoadModel, dynamic_steer_series
from sbw_eval.stack.sensors import DEG, SensorParams, fd_velocity, iir_lowpass
from sbw_eval.stack.truth import DEFAULT_MIN_EXCITATION_RAD

MODEL = LateralLoadModel.from_vehicle()
DYN = MODEL.dynamics_array()
SPEED = 35 / 3.6


def synthetic_drive(
    ratio: float,
    *,
    seed: int,
    speed: float = SPEED,
    amplitude_rad: float = 1.4,
    freq_hz: float = 0.3,
    duration_s: float = 6.0,
    inertia: float = 0.05,
    damping: float = 0.4,
    friction: float = 1.5,
    noise_nm: float = 0.2,
) -> pd.DataFrame:
    """Known linear rack (4.8) with stiffness ratio ``ratio``, quantized angle, noisy torque.

    The load is the estimator's own model: ``ratio · K̄_r θ_d`` with the load dynamics.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration_s / 1e-3)) * 1e-3
    w = 2 * np.pi * freq_hz
    theta = amplitude_rad * np.sin(w * t)
    omega = amplitude_rad * w * np.cos(w * t)
    accel = -amplitude_rad * w * w * np.sin(w * t)
    kbar = MODEL.stiffness_nm_per_rad(speed)
    torque = (
        inertia * accel
        + damping * omega
        + friction * np.sign(omega)
        + ratio * kbar * dynamic_steer_series(theta, np.full(t.size, speed), DYN, 1e-3)
        + noise_nm * rng.standard_normal(t.size)
    )
    delta = 0.1 * DEG
    sensed = delta * np.floor(theta / delta + 0.5)
    return pd.DataFrame(
        {
            "time_s": t,
            "rack_torque_nm": torque,
            "rack_angle_rad": sensed,
            "speed_mps": np.full(t.size, speed),
        }
    )


def test_table1_defaults_are_std_devs_squared():
    p = EstimatorParams()
    q = p.process_variances()
    np.testing.assert_allclose(q, np.array([2.7e-7, 1.9e-8, 3.5e-9, 5.2e-5]) ** 2, rtol=1e-15)
    assert p.measurement_variance_nm2 == 1.0
    assert p.initial_variance == (1e-4, 1e-6, 1e-6, 0.04)
    # the filter's damping and friction states are the sums with the tyre's (4.12t)
    np.testing.assert_array_equal(
        np.diag(p.initial_covariance()), [1e-4, 1e-6 + 1.0, 1e-6 + 0.25, 0.04]
    )
    assert p.estimate_inertia is False
    # variance of a random walk grows with time: 10 ms samples get 10x per sample
    q10 = replace(p, sample_time_s=10 * TABLE1_SAMPLE_TIME_S).process_variances()
    np.testing.assert_allclose(q10, 10 * q, rtol=1e-14)


@pytest.mark.slow
def test_kalman_step_equals_filterpy_on_random_sequence():
    rng = np.random.default_rng(20210901)
    n, steps = 4, 600
    a = rng.normal(size=(n, n))
    p0 = a @ a.T + 0.1 * np.eye(n)
    x0 = rng.normal(size=n)
    q = rng.uniform(1e-8, 1e-3, size=n)
    r = 0.7
    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.x = x0.reshape(n, 1).copy()
    kf.P = p0.copy()
    kf.F = np.eye(n)
    kf.Q = np.diag(q)
    kf.R = np.array([[r]])
    x, p = x0.copy(), p0.copy()
    for _ in range(steps):
        h = rng.normal(size=n) * rng.uniform(0.1, 5.0)
        y = float(rng.normal() * 3.0)
        x_in, p_in = x.copy(), p.copy()
        x_new, p_new = kalman_step(x, p, h, y, q, r)
        np.testing.assert_array_equal(x, x_in)  # inputs are left alone
        np.testing.assert_array_equal(p, p_in)
        x, p = x_new, p_new
        kf.H = h.reshape(1, n)
        kf.update(y)
        kf.predict()
        np.testing.assert_allclose(x, kf.x[:, 0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(p, kf.P, rtol=1e-10, atol=1e-14)


@pytest.mark.slow
def test_kalman_step_does_not_modify_inputs():
    x = np.array([0.05, 0.3, 2.0, 1.0])
    p = np.diag([1e-4, 1e-2, 0.25, 0.04])
    x0, p0 = x.copy(), p.copy()
    kalman_step(x, p, np.array([0.0, 1.0, 1.0, 3.0]), 5.0, np.full(4, 1e-9), 1.0)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(p, p0)


@pytest.mark.slow
def test_kalman_batch_equals_step_loop_and_gate():
    rng = np.random.default_rng(7)
    m, n = 300, 4
    hs = rng.normal(size=(m, n))
    ys = rng.normal(size=m)
    active = rng.uniform(size=m) > 0.3
    x0 = np.zeros(n)
    p0 = np.eye(n)
    q = np.full(n, 1e-6)
    xs, pdiag, xf, pf = kalman_batch(x0, p0, hs, ys, active, q, 1.0, np.full(n, -np.inf))
    x, p = x0.copy(), p0.copy()
    for k in range(m):
        if active[k]:
            x, p = kalman_step(x, p, hs[k], ys[k], q, 1.0)
        else:
            p = p + np.diag(q)
        np.testing.assert_allclose(xs[k], x, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(pdiag[k], np.diag(p), rtol=1e-14)
    np.testing.assert_allclose(xf, x, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(pf, p, rtol=1e-14)


def test_regression_row_inertia_and_sign():
    h, y = regression(5.0, 0.2, 0.5, -2.0, 6.0, 0.05, False, 1e-3)
    np.testing.assert_allclose(h, [0.0, 0.5, 1.0, 1.2])
    assert y == pytest.approx(5.0 + 0.05 * 2.0)  # known inertia term moved to Y
    h, y = regression(5.0, 0.2, -0.5, -2.0, 6.0, 0.05, True, 1e-3)
    np.testing.assert_allclose(h, [-2.0, -0.5, -1.0, 1.2])
    assert y == 5.0
    h, _ = regression(5.0, 0.2, 5e-4, 0.0, 6.0, 0.05, False, 1e-3)
    assert h[2] == 0.0  # inside the dead band: not sliding


def test_the_filter_on_the_sums_is_the_six_state_filter():
    # (4.12t): b_r, b_t on one column and F_r, F_t on another are one sum each to the
    # data; the 4-state filter on the sums, split by the priors, is the 6-state filter
    rng = np.random.default_rng(3)
    m = 3000
    hs = np.column_stack(
        [np.zeros(m), rng.normal(size=m), np.sign(rng.normal(size=m)), rng.normal(size=m)]
    )
    ys = hs @ np.array([0.0, -1.2, 0.8, 0.7]) + 0.1 * rng.normal(size=m)
    p = EstimatorParams(tyre_load_variance=(1.0, 0.25))
    x, cov = p.initial_state(), p.initial_covariance()
    q = p.process_variances()
    for k in range(m):
        x, cov = kalman_step(x, cov, hs[k], ys[k], q, 1.0)
    kf = KalmanFilter(dim_x=6, dim_z=1)
    x0 = p.initial_state()
    kf.x = np.array([*x0, 0.0, 0.0]).reshape(6, 1)
    kf.P = np.diag([*p.initial_variance, *p.tyre_load_variance])
    kf.Q = np.diag([*q, 0.0, 0.0])
    kf.R = np.array([[1.0]])
    for k in range(m):
        kf.H = np.array([[*hs[k], hs[k, 1], hs[k, 2]]])
        kf.update(ys[k])
        kf.predict()
    six = kf.x[:, 0]
    b_r, f_r, b_t, f_t = p.split_sums(x[1], x[2])
    assert x[3] == pytest.approx(six[3], abs=1e-9)  # the same Δ̂_k
    assert float(b_r) == pytest.approx(six[1], abs=1e-6)
    assert float(f_r) == pytest.approx(six[2], abs=1e-6)
    assert float(b_t) == pytest.approx(six[4], abs=1e-6)
    assert float(f_t) == pytest.approx(six[5], abs=1e-6)
    assert float(b_t) == pytest.approx(-1.5, abs=0.05)  # the tyre took the sum's change
    assert float(b_r) == pytest.approx(0.3, abs=1e-5)  # the rack stays at its value


def test_without_the_tyre_states_the_filter_is_the_four_state_one():
    p = EstimatorParams(tyre_load_variance=(0.0, 0.0))
    np.testing.assert_array_equal(p.rack_shares(), [1.0, 1.0])
    np.testing.assert_array_equal(p.initial_covariance(), np.diag(p.initial_variance))
    np.testing.assert_array_equal(
        p.lower_bounds(),
        [0.0, p.min_damping_nms_per_rad, p.min_friction_nm, p.min_stiffness_ratio],
    )
    b_r, f_r, b_t, f_t = p.split_sums(0.5, 1.5)
    assert (float(b_r), float(f_r), float(b_t), float(f_t)) == (0.5, 1.5, 0.0, 0.0)


def test_the_bounds_hold_the_rack_share_not_the_tyre():
    p = EstimatorParams(min_damping_nms_per_rad=0.1, min_friction_nm=0.5)
    lower = p.lower_bounds()
    b_r, f_r, _, _ = p.split_sums(lower[1], lower[2])
    assert float(b_r) == pytest.approx(0.1) and float(f_r) == pytest.approx(0.5)
    assert lower[1] < -1e4 and lower[2] < -1e4  # the tyre's parts are free


@pytest.mark.parametrize(
    "value", [(1.0,), (1.0, 2.0, 3.0), [1.0, 0.25], (-1.0, 0.25), (1.0, float("nan"))]
)
def test_bad_tyre_load_variance_is_refused(value):
    with pytest.raises(ParameterError, match="tyre_load_variance"):
        EstimatorParams(tyre_load_variance=value)


def test_stick_band_leaves_a_stuck_sample_out():
    # below the band the row and the measurement are 0 (4.12s); at the band it is kept
    h, y = regression(5.0, 0.2, 0.049, -2.0, 6.0, 0.05, False, 1e-3, 0.3, 0.05)
    np.testing.assert_array_equal(h, np.zeros(4))
    assert y == 0.0
    h, y = regression(5.0, 0.2, -0.05, -2.0, 6.0, 0.05, False, 1e-3, 0.3, 0.05)
    np.testing.assert_allclose(h, [0.0, -0.05, -1.0, 1.2])
    assert y == pytest.approx(5.0 + 0.05 * 2.0 + 0.3 * 0.05)


def test_stick_band_removes_the_turning_point_bias():
    # A rack that sticks at each turning point: the load is exactly 0.8 K θ, the
    # friction F sgn θ̇ while it slides and, stuck, swings linearly from +F to −F.
    # The estimator's velocity lags by the IIR (5.3) and keeps the old sign into the
    # stick.  Least squares of the pre-filtered rows with b and F known (the
    # estimator's design) reads the ratio exactly with the band, and low without it.
    dt, f, amp, k_bar, fric, stuck_s = 1e-3, 1.0, 0.05, 60.0, 2.0, 0.04
    t = np.arange(0.0, 10.0, dt)
    phase = 2 * np.pi * f * t
    theta = amp * np.sin(phase)
    omega = amp * 2 * np.pi * f * np.cos(phase)
    # stuck for stuck_s after each reversal: θ held, ω = 0, friction ramps
    half = 0.5 / f
    since = np.mod(t - 0.25 / f, half)  # time since the last turning point
    stuck = since < stuck_s
    turn = t - since
    theta = np.where(stuck, amp * np.sin(2 * np.pi * f * turn), theta)
    omega = np.where(stuck, 0.0, omega)
    sign_before = np.sign(np.cos(2 * np.pi * f * (turn - 1e-3)))
    fr = np.where(stuck, sign_before * fric * (1 - 2 * since / stuck_s), fric * np.sign(omega))
    torque = 0.8 * k_bar * theta + fr
    pole = EstimatorParams().prefilter_pole()
    omega_iir = np.empty_like(omega)  # the estimator's lagged velocity (5.3), γ = 0.85
    acc = 0.0
    for k in range(t.size):
        acc = 0.85 * acc + 0.15 * omega[k]
        omega_iir[k] = acc

    def ratio(band: float) -> float:
        hs = np.empty((t.size, 4))
        ys = np.empty(t.size)
        for k in range(t.size):
            hs[k], ys[k] = regression(
                torque[k], theta[k], omega_iir[k], 0.0, k_bar, 0.0, False, 1e-3, 0.0, band
            )
        hs, ys = prefilter_rows(hs, ys, pole)
        y_known = ys - fric * hs[:, 2]  # b = 0, F known: the ratio alone is free
        col = hs[:, 3]
        return float(col @ y_known / (col @ col))

    assert ratio(0.05) == pytest.approx(0.8, rel=1e-9)
    assert ratio(0.0) < 0.8 * 0.97  # the stuck rack's friction reads as a softer road


def test_stick_band_is_one_quantum_step_of_the_filtered_velocity():
    # one step of 0.02 deg moves the IIR velocity (γ = 0.85, 1 ms) by 0.15 · Δ/T (4.12s)
    quantum = 0.15 * np.deg2rad(0.02) / 1e-3
    assert stick_band_of(0.01, 1.0, 0.85, np.deg2rad(0.02), 1e-3) == pytest.approx(quantum)
    assert quantum == pytest.approx(0.05236, abs=1e-5)
    p = EstimatorParams()
    band = p.stick_band(iir_gamma=0.85, resolution_rad=np.deg2rad(0.02), update_period_s=1e-3)
    assert band == pytest.approx(quantum)
    # a slower sensor updates less often: the step is spread over its period
    assert p.stick_band(
        iir_gamma=0.85, resolution_rad=np.deg2rad(0.02), update_period_s=4e-3
    ) == pytest.approx(0.01309, abs=1e-5)  # fmt: skip
    # the floor holds for a fine sensor; quanta 0 leaves the floor alone
    assert p.stick_band(iir_gamma=0.85, resolution_rad=1e-6, update_period_s=1e-3) == 0.01
    off = replace(p, stick_band_quanta=0.0)
    assert off.stick_band(iir_gamma=0.5, resolution_rad=1.0, update_period_s=1e-3) == 0.01


def test_rack_sensor_terms_are_the_sensors_stick_band_and_alignment_pole():
    sensor = SensorParams(resolution_rad=np.deg2rad(0.02), sample_time_s=4e-3, iir_gamma=0.85)
    p = EstimatorParams()
    stick, pole = p.rack_sensor_terms(sensor)
    assert stick == pytest.approx(0.01309, abs=1e-5)  # one step spread over 4 ms (4.12s)
    tau = 4e-3 * 0.85 / 0.15  # the IIR's group delay (4.12l)
    assert pole == pytest.approx(tau / (tau + p.sample_time_s), rel=1e-12)
    assert replace(p, align_lag=False).rack_sensor_terms(sensor) == (stick, 0.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [("stick_band_quanta", -1.0), ("stick_band_quanta", float("nan")), ("align_lag", 1)],
)
def test_bad_stick_band_and_alignment_options_name_the_field(field, value):
    with pytest.raises(ParameterError, match=field):
        EstimatorParams(**{field: value})


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"iir_gamma": 1.0, "resolution_rad": 1e-3, "update_period_s": 1e-3}, "iir_gamma"),
        ({"iir_gamma": 0.8, "resolution_rad": -1e-3, "update_period_s": 1e-3}, "resolution_rad"),
        ({"iir_gamma": 0.8, "resolution_rad": 1e-3, "update_period_s": 0.0}, "update_period_s"),
    ],
)
def test_stick_band_rejects_a_bad_sensor(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        EstimatorParams().stick_band(**kwargs)


def test_align_pole_matches_the_velocity_filters_group_delay():
    assert align_pole(0.85, 1e-3, 1e-3) == pytest.approx(0.85)  # a sensor at every sample
    a = align_pole(0.85, 4e-3, 1e-3)  # every 4th sample: τ = 4 T γ/(1 − γ)
    assert a * 1e-3 / (1 - a) == pytest.approx(4e-3 * 0.85 / 0.15)
    state = np.array([1.0, 2.0])
    assert align_step(state, 5.0, 7.0, 0.0) == (5.0, 7.0)  # pole 0 passes through
    torque, theta = align_series(np.array([3.0, 3.0]), np.array([0.1, 0.1]), 0.9)
    np.testing.assert_allclose(torque, 3.0)  # started on the first sample: at rest
    np.testing.assert_allclose(theta, 0.1)


def test_lag_alignment_removes_the_velocity_lag_from_the_stiffness():
    # Y = b ω + Δ K̄ θ exactly on a 1 Hz weave; the damping column is the IIR velocity
    # (γ = 0.85), which lags by τ = γT/(1 − γ): fitted against the unlagged Y and θ the
    # ratio reads low by about b τ ω²/K̄; with Y and θ lagged alike (4.12l) it is exact
    # to the IIR's departure from a pure delay.
    dt, f, k_bar, b, ratio = 1e-3, 1.0, 40.0, 2.0, 0.7
    t = np.arange(0.0, 8.0, dt)
    w0 = 2 * np.pi * f
    theta = 0.05 * np.sin(w0 * t)
    omega = 0.05 * w0 * np.cos(w0 * t)
    y = b * omega + ratio * k_bar * theta
    omega_iir = np.empty_like(omega)
    acc = 0.0
    for k in range(t.size):
        acc = iir_lowpass(acc, omega[k], 0.85)  # (5.3)
        omega_iir[k] = acc
    late = t > 2.0

    def fit(yy: np.ndarray, th: np.ndarray) -> float:
        h = np.column_stack([omega_iir, k_bar * th])[late]
        return float(np.linalg.lstsq(h, yy[late], rcond=None)[0][1])

    tau = 0.85 * dt / 0.15
    plain = fit(y, theta)
    assert plain - ratio == pytest.approx(-b * tau * w0**2 / k_bar, rel=0.1)
    y_a, th_a = align_series(y, theta, align_pole(0.85, dt, dt))
    assert abs(fit(y_a, th_a) - ratio) < 0.05 * abs(plain - ratio)


def test_rack_signals_compose_sensor_functions():
    rng = np.random.default_rng(11)
    t = np.cumsum(rng.uniform(0.9e-3, 1.1e-3, size=200))
    angle = np.cumsum(rng.normal(size=200)) * 1e-3
    w_fd, w_iir, acc = rack_signals(t, angle, 0.93)
    fd_prev = iir_prev = acc_prev = 0.0
    for k in range(1, 200):
        dt = t[k] - t[k - 1]
        fd = fd_velocity(angle[k], angle[k - 1], dt)
        iir = iir_lowpass(iir_prev, fd, 0.93)
        a = iir_lowpass(acc_prev, fd_velocity(iir, iir_prev, dt), 0.93)
        assert w_fd[k] == pytest.approx(fd, rel=1e-14)
        assert w_iir[k] == pytest.approx(iir, rel=1e-14, abs=1e-300)
        assert acc[k] == pytest.approx(a, rel=1e-12, abs=1e-300)
        fd_prev, iir_prev, acc_prev = fd, iir, a
    assert w_fd[0] == w_iir[0] == acc[0] == 0.0
    assert fd_prev == pytest.approx(w_fd[-1])


@pytest.mark.slow  # 0.7-1.4 s of CPU warm per ratio
@pytest.mark.parametrize("ratio", [0.6, 1.0])
def test_estimate_converges_on_known_linear_rack(ratio):
    df = synthetic_drive(ratio, seed=100 + int(ratio * 10))
    out = estimate_offline(df)
    s = out["stiffness_ratio"].to_numpy()
    t = out["time_s"].to_numpy()
    settled = t >= 2.0
    assert np.all(np.abs(s[settled] / ratio - 1.0) < 0.10)
    # 6 %: b̂ and F̂ are held near nominal (0.3, 2) while this rack has 0.4, 1.5; the
    # load dynamics' column has a part along θ̇ that carries some of that into Δ̂
    assert abs(s[-1] / ratio - 1.0) < 0.06
    # updated throughout once the weave has moved the rack: the excitation gate opens
    # within the first samples of a weave from rest, the band gate one window after the
    # start's rate step (U.7), (U.8)
    assert np.all(out["updated"][t >= 1.0])
    # b and F stay sane (they freeze near where the data put them, SPEC trap)
    assert 0.0 < out["damping_nms_per_rad"].iloc[-1] < 1.0
    assert 0.5 < out["friction_nm"].iloc[-1] < 3.0
    # inertia is held at its nominal value by default
    assert np.all(out["inertia_kgm2"] == EstimatorParams().initial_inertia_kgm2)
    np.testing.assert_allclose(
        out["stiffness_nm_per_rad"], s * MODEL.stiffness_nm_per_rad(SPEED), rtol=1e-14
    )


@pytest.mark.slow
def test_wet_reads_below_dry():
    dry = estimate_offline(synthetic_drive(1.0, seed=1))["stiffness_ratio"].iloc[-1]
    wet = estimate_offline(synthetic_drive(0.6, seed=2))["stiffness_ratio"].iloc[-1]
    assert dry - wet == pytest.approx(0.4, abs=0.05)


@pytest.mark.slow  # 0.7 s of CPU warm
def test_estimated_inertia_mode_also_converges():
    p = EstimatorParams(estimate_inertia=True)
    out = estimate_offline(synthetic_drive(0.8, seed=5, noise_nm=0.05), params=p)
    assert out["stiffness_ratio"].iloc[-1] == pytest.approx(0.8, rel=0.10)


def _engines_agree(df, **kwargs):
    """The compiled offline engine equals filterpy's column for column; the reference frame."""
    ref = estimate_offline(df, engine="filterpy", **kwargs)
    fast = estimate_offline(df, engine="numba", **kwargs)
    assert list(ref.columns) == list(fast.columns)
    for col in ref.columns:
        np.testing.assert_allclose(
            fast[col].to_numpy(dtype=float), ref[col].to_numpy(dtype=float),
            rtol=1e-10, atol=1e-13, err_msg=col,
        )  # fmt: skip
    return ref


@pytest.mark.slow
def test_compiled_engine_reproduces_reference():
    df = synthetic_drive(0.7, seed=9, duration_s=3.0)
    df.loc[:500, "speed_mps"] = 1.0  # below the 10 km/h gate at the start
    ref = _engines_agree(df)
    assert not ref["updated"].iloc[:501].any() and ref["updated"].iloc[1000:].all()


def test_speed_gate_holds_estimate_and_grows_covariance():
    est = RoadEstimator(EstimatorParams(excitation_threshold_rad=0.0, band_limit_hz=0.0))
    # the speed gate alone
    x0, p0 = est.state, est.covariance
    e = est.update(10.0, 0.3, 1.0, 0.0, 1.0)  # 3.6 km/h < 10 km/h
    assert not e.updated and e.innovation_nm == 0.0
    np.testing.assert_array_equal(est.state, x0)
    np.testing.assert_allclose(est.covariance, p0 + np.diag(est.params.process_variances()))
    e = est.update(10.0, 0.3, 1.0, 0.0, SPEED)
    assert e.updated and e.innovation_nm != 0.0
    assert e.stiffness_ratio == est.stiffness_ratio != x0[3]
    est.reset()
    np.testing.assert_array_equal(est.state, x0)


def test_never_nan_for_finite_inputs():
    rng = np.random.default_rng(42)
    est = RoadEstimator()
    for k in range(3000):
        scale = 10.0 ** rng.integers(-3, 4)
        args = rng.normal(size=4) * scale
        if k % 7 == 0:
            args[:] = 0.0
        speed = float(rng.choice([0.0, 2.0, SPEED, 40.0, 200.0]))
        e = est.update(*(float(a) for a in args), speed)
        values = [
            e.inertia_kgm2,
            e.damping_nms_per_rad,
            e.friction_nm,
            e.stiffness_ratio,
            e.stiffness_ratio_std,
            e.lateral_stiffness_nm_per_rad,
            e.innovation_nm,
            e.stiffness_nm_per_rad,
        ]
        assert np.all(np.isfinite(values))
    assert np.all(np.isfinite(est.covariance))


@pytest.mark.slow
def test_offline_csv_round_trip(tmp_path):
    df = synthetic_drive(0.8, seed=3, duration_s=2.0)
    path = tmp_path / "drive.csv"
    df.to_csv(path, index=False)
    from_file = estimate_offline(path)
    from_str = estimate_offline(str(path))
    from_frame = estimate_offline(df)
    assert len(from_file) == len(df)
    for col in (
        "time_s",
        "stiffness_ratio",
        "damping_nms_per_rad",
        "friction_nm",
        "inertia_kgm2",
        "stiffness_ratio_std",
        "lateral_stiffness_nm_per_rad",
        "innovation_nm",
    ):
        assert col in from_file.columns
        np.testing.assert_allclose(from_file[col], from_frame[col], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(from_file[col], from_str[col])
    out = tmp_path / "estimates.csv"
    from_file.to_csv(out, index=False)
    back = pd.read_csv(out)
    np.testing.assert_allclose(back["stiffness_ratio"], from_file["stiffness_ratio"], rtol=1e-12)


def _bad_frames():
    base = synthetic_drive(1.0, seed=0, duration_s=0.05)
    missing = base.drop(columns=["rack_angle_rad"])
    nan = base.copy()
    nan.loc[10, "rack_torque_nm"] = np.nan
    inf = base.copy()
    inf.loc[3, "rack_angle_rad"] = np.inf
    backwards = base.copy()
    backwards.loc[20, "time_s"] = backwards.loc[19, "time_s"]
    negative = base.copy()
    negative.loc[5, "speed_mps"] = -1.0
    text = base.copy()
    text["speed_mps"] = text["speed_mps"].astype(object)
    text.loc[2, "speed_mps"] = "fast"
    return [
        ("rack_angle_rad", missing),
        ("rack_torque_nm", nan),
        ("rack_angle_rad", inf),
        ("time_s", backwards),
        ("speed_mps", negative),
        ("speed_mps", text),
        ("time_s", base.iloc[:1]),
    ]


@pytest.mark.parametrize(("column", "frame"), _bad_frames())
def test_bad_frame_raises_naming_column(column, frame):
    with pytest.raises(ParameterError) as info:
        estimate_offline(frame)
    assert info.value.field == column


@pytest.mark.parametrize(("column", "frame"), _bad_frames())
def test_bad_csv_raises_config_error_naming_column(column, frame, tmp_path):
    path = tmp_path / "bad.csv"
    frame.to_csv(path, index=False)
    with pytest.raises(ConfigFileError) as info:
        estimate_offline(path)
    assert column in str(info.value)
    assert info.value.path == str(path)


def test_missing_or_malformed_file(tmp_path):
    with pytest.raises(ConfigFileError, match="not found"):
        estimate_offline(tmp_path / "nope.csv")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ConfigFileError, match="malformed"):
        estimate_offline(empty)
    with pytest.raises(ParameterError) as info:
        estimate_offline(42)  # type: ignore[arg-type]
    assert info.value.field == "df"
    with pytest.raises(ParameterError) as info:
        estimate_offline(synthetic_drive(1.0, seed=0, duration_s=0.01), engine="gpu")  # type: ignore[arg-type]
    assert info.value.field == "engine"


def test_input_columns_are_documented_names():
    assert INPUT_COLUMNS == ("time_s", "rack_torque_nm", "rack_angle_rad", "speed_mps")


@pytest.mark.parametrize(
    ("field", "position"),
    [
        ("rack_torque_nm", 0),
        ("theta_r_sen_rad", 1),
        ("omega_r_rad_s", 2),
        ("accel_r_rad_s2", 3),
        ("speed_mps", 4),
    ],
)
def test_update_rejects_non_finite_naming_field(field, position):
    args = [1.0, 0.1, 0.2, 0.0, SPEED]
    args[position] = float("nan")
    with pytest.raises(ParameterError) as info:
        RoadEstimator().update(*args)
    assert info.value.field == field


def test_update_rejects_negative_speed():
    with pytest.raises(ParameterError) as info:
        RoadEstimator().update(1.0, 0.1, 0.2, 0.0, -3.0)
    assert info.value.field == "speed_mps"


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("measurement_variance_nm2", {"measurement_variance_nm2": 0.0}),
        ("stiffness_ratio_walk_std", {"stiffness_ratio_walk_std": -1.0}),
        ("initial_variance", {"initial_variance": (1.0, 1.0)}),
        ("initial_variance[2]", {"initial_variance": (1.0, 1.0, -1.0, 1.0)}),
        ("estimate_inertia", {"estimate_inertia": 1}),
        ("sample_time_s", {"sample_time_s": 0.0}),
        ("initial_stiffness_ratio", {"initial_stiffness_ratio": float("nan")}),
    ],
)
def test_params_validation_names_field(field, kwargs):
    with pytest.raises(ParameterError) as info:
        EstimatorParams(**kwargs)
    assert info.value.field == field


@pytest.mark.slow
def test_regression_rows_match_scalar_regression():
    df = synthetic_drive(1.0, seed=4, duration_s=0.2)
    t = df["time_s"].to_numpy()
    ang = df["rack_angle_rad"].to_numpy()
    _, w, acc = rack_signals(t, ang, 0.93)
    spd = df["speed_mps"].to_numpy()
    table = (np.array([5.0, 15.0]), np.array([0.8, -0.4]))
    hs, ys, active, kbar = regression_rows(
        df["rack_torque_nm"].to_numpy(), ang, w, acc, spd, *MODEL.as_array(), 0.05, False, 1e-3,
        0.02, 2.0, *table,
    )  # fmt: skip
    bt = 0.8 + (SPEED - 5.0) / 10.0 * (-1.2)  # the table interpolated at 35 km/h
    assert np.any(np.abs(w) < 0.02) and np.any(np.abs(w) >= 0.02)  # both kinds of row
    for k in range(0, len(t), 37):
        h, y = regression(
            df["rack_torque_nm"].iloc[k], ang[k], w[k], acc[k], kbar[k], 0.05, False, 1e-3, bt,
            0.02,
        )  # fmt: skip
        np.testing.assert_array_equal(hs[k], h)
        assert ys[k] == pytest.approx(y, rel=1e-14, abs=1e-14)
        _, y0 = regression(
            df["rack_torque_nm"].iloc[k], ang[k], w[k], acc[k], kbar[k], 0.05, False, 1e-3
        )
        if abs(w[k]) >= 0.02:
            assert y0 - y == pytest.approx(bt * w[k], rel=1e-12, abs=1e-15)  # the known term
    assert np.all(active)
    np.testing.assert_allclose(kbar, MODEL.stiffness_nm_per_rad(spd), rtol=1e-14)


@pytest.mark.slow
def test_decoupled_and_in_place_steps_equal_the_reference_step() -> None:
    from sbw_eval.stack.estimator import (
        kalman_step,
        kalman_step_decoupled,
        kalman_step_inplace,
    )

    rng = np.random.default_rng(11)
    q = np.array([1e-9, 3e-10, 2e-9, 5e-9])
    x_ref = np.array([0.05, 0.3, 2.0, 1.0])
    p_ref = np.diag([1e-4, 1e-2, 0.25, 0.04])
    x_in, p_in = x_ref.copy(), p_ref.copy()
    x_dc, p_dc = x_ref.copy(), p_ref.copy()
    work = np.zeros((6, 4))
    for _ in range(2000):
        h = np.array([0.0, *rng.normal(size=3)])
        y = float(rng.normal())
        x_ref, p_ref = kalman_step(x_ref, p_ref, h, y, q, 1.0)
        kalman_step_inplace(x_in, p_in, h, y, q, 1.0, work)
        kalman_step_decoupled(x_dc, p_dc, h, y, q, 1.0)
    np.testing.assert_allclose(x_in, x_ref, rtol=1e-10)
    np.testing.assert_allclose(x_dc, x_ref, rtol=1e-10)
    np.testing.assert_allclose(p_dc, p_ref, rtol=1e-8, atol=1e-18)
    np.testing.assert_allclose(p_in, p_ref, rtol=1e-8, atol=1e-18)


# --- measurement pre-filter and projection ------------------------------------------------
def test_prefilter_keeps_an_exact_linear_regression_exact():
    rng = np.random.default_rng(3)
    hs = rng.normal(size=(2000, 4))
    x = np.array([0.0, 0.3, 2.0, 0.7])
    ys = hs @ x
    hf, yf = prefilter_rows(hs, ys, EstimatorParams().prefilter_pole())
    np.testing.assert_allclose(yf, hf @ x, rtol=0, atol=1e-12)  # Y_f = H_f X
    # and it is a low pass: a 200 Hz tone is attenuated more than 100 times
    t = np.arange(2000) * 1e-3
    tone = np.sin(2 * np.pi * 200 * t)
    _, out = prefilter_rows(np.zeros((2000, 4)), tone, EstimatorParams().prefilter_pole())
    assert np.abs(out[500:]).max() < 0.01
    assert EstimatorParams(prefilter_hz=0.0).prefilter_pole() == 0.0


def test_rack_chatter_no_longer_biases_the_closed_loop_estimate():
    """Rack-force feel, dry, 80 km/h weave: the chatter bias is gone.

    With the former measurement path (no pre-filter, wide b/F priors, ε = 0.05 rad/s,
    no stick band, no lag alignment) the chattering rack makes the estimate read low by
    0.26 (computed); with the defaults it is within 0.05 (mean over 8–20 s).
    """
    from sbw_eval.stack.simulate import simulate
    from sbw_eval.studies.road_estimate import study_config, weave_inputs

    new = study_config("rack-force")
    old = replace(
        new,
        estimator=replace(
            new.estimator,
            prefilter_hz=0.0,
            initial_variance=(1e-4, 1e-2, 0.25, 0.04),
            stick_band_rad_s=0.0,
            stick_band_quanta=0.0,
            align_lag=False,
        ),
        smc=replace(new.smc, friction_velocity_rad_s=0.05),
    )
    bias = {}
    for name, cfg in (("old", old), ("new", new)):
        df = simulate(cfg, weave_inputs(80.0, 0.85, 20.0))
        late = df["time_s"] >= 8.0
        bias[name] = float((df["est_stiffness_ratio"] - df["true_stiffness_ratio"])[late].mean())
    assert bias["old"] < -0.12
    assert abs(bias["new"]) < 0.05


@pytest.mark.slow
def test_projection_keeps_damping_and_friction_physical_in_both_engines():
    df = synthetic_drive(1.0, seed=6, damping=-0.5, friction=-1.0, duration_s=8.0)
    p = EstimatorParams(initial_variance=(1e-4, 1e-2, 0.25, 0.04), min_friction_nm=0.1)
    ref = estimate_offline(df, params=p, engine="filterpy")
    fast = estimate_offline(df, params=p, engine="numba")
    for out in (ref, fast):
        assert (out["damping_nms_per_rad"] >= 0.0).all()
        assert (out["friction_nm"] >= 0.1).all()
        assert (out["inertia_kgm2"] >= 0.0).all()
    np.testing.assert_allclose(fast["stiffness_ratio"], ref["stiffness_ratio"], atol=1e-9)
    # without the projection the same data drive both negative
    hs, ys, active, _ = regression_rows(
        df["rack_torque_nm"].to_numpy(),
        dynamic_steer_series(
            df["rack_angle_rad"].to_numpy(), df["speed_mps"].to_numpy(), DYN, 1e-3
        ),
        *rack_signals(df["time_s"].to_numpy(), df["rack_angle_rad"].to_numpy(), 0.93)[1:],
        df["speed_mps"].to_numpy(), *MODEL.as_array(), p.initial_inertia_kgm2, False,
        p.sign_deadband_rad_s, p.stick_band_rad_s, p.min_speed_mps, np.zeros(0), np.zeros(0),
    )  # fmt: skip
    hs, ys = prefilter_rows(hs, ys, p.prefilter_pole())
    free, _, _, _ = kalman_batch(
        p.initial_state(), p.initial_covariance(), hs, ys, active, p.process_variances(),
        p.measurement_variance_nm2, np.full(4, -np.inf),
    )  # fmt: skip
    assert free[-1, 1] < 0.0 and free[-1, 2] < 0.0


@pytest.mark.slow
def test_default_priors_hold_damping_and_friction_at_nominal():
    df = synthetic_drive(0.8, seed=8, damping=1.2, friction=0.8, duration_s=20.0)
    out = estimate_offline(df, engine="numba")
    p = EstimatorParams()
    assert abs(out["damping_nms_per_rad"].iloc[-1] - p.initial_damping_nms_per_rad) < 0.05
    assert abs(out["friction_nm"].iloc[-1] - p.initial_friction_nm) < 0.05
    # the rack's extra damping and friction are in the columns the tyre states share (4.12t):
    # their sums follow the data while the rack's shares hold
    assert abs(out["damping_nms_per_rad"].iloc[-1] + out["tyre_damping_nms_per_rad"].iloc[-1]
               - 1.2) < 0.3  # fmt: skip
    wide = estimate_offline(
        df,
        params=EstimatorParams(
            initial_variance=(1e-4, 1e-2, 0.25, 0.04), tyre_load_variance=(0.0, 0.0)
        ),
        engine="numba",
    )
    assert abs(wide["damping_nms_per_rad"].iloc[-1] - 1.2) < 0.3  # wide priors follow the data
    assert wide["tyre_damping_nms_per_rad"].abs().max() < 1e-12


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("prefilter_hz", {"prefilter_hz": -1.0}),
        ("prefilter_hz", {"prefilter_hz": 1e3}),
        ("prefilter_hz", {"prefilter_hz": float("nan")}),
        ("min_damping_nms_per_rad", {"min_damping_nms_per_rad": -0.1}),
        ("min_friction_nm", {"min_friction_nm": float("inf")}),
        ("min_stiffness_ratio", {"min_stiffness_ratio": -0.1}),
    ],
)
def test_prefilter_and_bounds_are_validated(field, kwargs):
    with pytest.raises(ParameterError, match=field):
        EstimatorParams(**kwargs)


@pytest.mark.slow
def test_stiffness_ratio_never_leaves_its_physical_range():
    """A rack load that falls as the rack turns (a negative ratio) reads 0, not below."""
    df = synthetic_drive(-0.3, seed=9, duration_s=8.0)
    without_tyre = EstimatorParams(tyre_load_variance=(0.0, 0.0))
    for engine in ("filterpy", "numba"):
        out = estimate_offline(df, engine=engine)  # type: ignore[arg-type]
        assert (out["stiffness_ratio"] >= 0.0).all()
        assert out["stiffness_ratio"].iloc[-1] < 0.15  # the tyre states (4.12t) take some
        out = estimate_offline(df, params=without_tyre, engine=engine)  # type: ignore[arg-type]
        assert (out["stiffness_ratio"] >= 0.0).all()
        assert out["stiffness_ratio"].iloc[-1] < 0.05
        assert (out["stiffness_ratio"] == 0.0).mean() > 0.5  # held at the bound


def test_excitation_measure_is_the_rms_about_the_mean_of_a_weave():
    """The online measure of a weave about the centre: a local, lower reading of its RMS."""
    t = np.arange(20_000) * 1e-3
    amp = 0.05
    theta = amp * np.sin(2 * np.pi * 0.3 * t)
    exc = excitation_series(theta, EstimatorParams().excitation_pole())
    late = exc[t >= 10.0]
    rms = amp / np.sqrt(2)  # the segment's θ_exc of this weave
    # a causal window of 0.5 s reads 0.50-0.83 of it at 0.3 Hz (conservative: it closes first)
    assert 0.45 * rms < late.min() and late.max() < 0.9 * rms
    exc_slow = excitation_series(
        0.2 * np.sin(2 * np.pi * 0.15 * t), EstimatorParams().excitation_pole()
    )
    assert exc_slow[t >= 10.0].min() > EXCITATION_THRESHOLD_RAD  # a slow weave stays open
    assert excitation_series(np.full(100, 0.3), 0.99).max() == 0.0  # a held rack: none
    assert EXCITATION_THRESHOLD_RAD == DEFAULT_MIN_EXCITATION_RAD  # the identifiability rule


def test_excitation_gate_holds_estimate_and_covariance_on_a_straight():
    """Above the speed gate without excitation neither the update nor the walk runs."""
    est = RoadEstimator()
    x0, p0 = est.state, est.covariance
    for _ in range(200):  # a rack held at 0.3 rad, at speed: no information
        e = est.update(10.0, 0.3, 0.0, 0.0, SPEED)
        assert not e.updated and e.excitation_rad == 0.0
    np.testing.assert_array_equal(est.state, x0)
    np.testing.assert_array_equal(est.covariance, p0)
    est.reset()
    e = est.update(10.0, 0.0, 0.0, 0.0, SPEED)
    e = est.update(10.0, 0.5, 1.0, 0.0, SPEED)  # a step of the rack: excited
    assert e.excitation_rad > EXCITATION_THRESHOLD_RAD and e.updated


@pytest.mark.slow
def test_compiled_engine_reproduces_reference_across_the_gate():
    """Weave, straight (gate closed), weave again: filterpy = compiled, estimate held between."""
    df = synthetic_drive(0.7, seed=11, duration_s=9.0)
    k = np.arange(len(df))
    straight = (k >= 2000) & (k < 8000)
    df.loc[straight, "rack_angle_rad"] = 0.0
    df.loc[straight, "rack_torque_nm"] = 0.3 * np.random.default_rng(3).standard_normal(
        int(straight.sum())
    )  # noise only: what the filter would have followed without the gate
    ref = _engines_agree(df)
    held = ~ref["updated"].to_numpy() & straight
    # the variance of the 0.8 rad step decays as exp(-t/τ): closed 4-5 s after it
    assert held[7000:8000].all() and not held[:6000].any()
    # the weave again: its restart at full rate is outside the load model's band for a
    # moment and held one window after (U.7), (U.8), then open
    assert not ref["updated"].to_numpy()[8010:8500].any()
    assert ref["updated"].to_numpy()[8600:].all()
    first = int(np.argmax(held))
    s = ref["stiffness_ratio"].to_numpy()
    sd = ref["stiffness_ratio_std"].to_numpy()
    assert np.all(s[held] == s[first]) and np.all(sd[held] == sd[first])
    ungated = estimate_offline(
        df, params=EstimatorParams(excitation_threshold_rad=0.0, band_limit_hz=0.0)
    )
    assert ungated["updated"].to_numpy()[straight].all()  # the gates off: the old filter
    assert not np.all(ungated["stiffness_ratio_std"].to_numpy()[straight] == sd[first])


def test_band_step_holds_a_window_after_a_fast_sample_and_not_without_a_gain():
    """(U.7), (U.8): out of band sets the hold, in band counts it down, gain 0 never holds."""
    assert band_step(0.0, 1.0, 0.01, 10.0, 500) == 500.0  # 1 rad/s > 10 * 0.01
    assert band_step(0.0, 0.05, 0.01, 10.0, 500) == 0.0
    assert band_step(500.0, 0.05, 0.01, 10.0, 500) == 499.0
    assert band_step(3.0, 1e3, 0.0, 0.0, 500) == 2.0  # the gate off
    p = EstimatorParams()
    assert p.band_hold_samples() == 500  # one excitation window at 1 kHz
    assert p.band_gain() == pytest.approx(2 * np.pi * np.sqrt(2) * 2.0)
    assert EstimatorParams(band_limit_hz=0.0).band_gain() == 0.0
    with pytest.raises(ParameterError, match="band_limit_hz"):
        EstimatorParams(band_limit_hz=-1.0)


def test_band_gate_passes_the_weaves_and_holds_a_snap_back():
    """Weaves to 1.2 Hz stay in the band after their first window; a 0.15 s snap does not."""
    p = EstimatorParams()
    t = np.arange(12_000) * 1e-3
    for f in (0.15, 0.3, 1.0, 1.2):
        for amp in (0.05, 1.4):
            theta = amp * np.sin(2 * np.pi * f * t)
            omega = amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
            exc = excitation_series(theta, p.excitation_pole())
            held = band_series(omega, exc, p.band_gain(), p.band_hold_samples())
            assert not held[t >= 1.5].any(), (f, amp)
    # released at 1 rad, back at 0.1 rad 0.15 s later (half a cosine), then at rest
    snap = np.minimum(t, 0.15)
    theta = 0.55 + 0.45 * np.cos(np.pi * snap / 0.15)
    omega = np.where(t < 0.15, -0.45 * np.pi / 0.15 * np.sin(np.pi * snap / 0.15), 0.0)
    exc = excitation_series(theta, p.excitation_pole())
    held = band_series(omega, exc, p.band_gain(), p.band_hold_samples())
    fast = np.abs(omega) > p.band_gain() * exc  # (U.7): from its start to 0.13 s
    assert t[fast][0] < 0.01 and 0.1 < t[fast][-1] < 0.15
    last = t[fast][-1]
    assert held[(t >= t[fast][0]) & (t < last + 0.5 - 1e-6)].all()  # and one window after (U.8)
    assert not held[t > last + 0.5 + 1e-6].any()
    assert t[exc >= EXCITATION_THRESHOLD_RAD][0] > 0.02  # the excitation gate alone opens


@pytest.mark.slow
def test_compiled_engine_reproduces_reference_across_the_band_gate():
    """A snap-back in a weave: filterpy = compiled, the estimate held through it."""
    df = synthetic_drive(0.7, seed=5, duration_s=6.0, amplitude_rad=0.3)
    k = np.arange(len(df))
    snap = (k >= 3000) & (k < 3150)
    step = 0.45 * (1 - np.cos(np.pi * (k[snap] - 3000) / 150))
    df.loc[snap, "rack_angle_rad"] += step
    df.loc[k >= 3150, "rack_angle_rad"] += 0.9
    df.loc[snap, "rack_torque_nm"] -= 30.0  # a load the quasi-static model does not hold for
    ref = _engines_agree(df)
    updated = ref["updated"].to_numpy()
    # out of the band once the pre-filtered rate has caught up (60 ms), one window after
    assert updated[2000:3000].all() and not updated[3070:3650].any() and updated[3700:].all()
    s = ref["stiffness_ratio"].to_numpy()
    assert np.all(s[3070:3650] == s[3070]) and s[3070] > 0.6  # held, not collapsed
    ungated = estimate_offline(df, params=EstimatorParams(band_limit_hz=0.0))
    # the gate off: it falls (to 0.51 from 0.70; below 0.1 without the tyre states (4.12t))
    assert ungated["stiffness_ratio"].to_numpy()[3000:3650].min() < 0.75 * s[3070]
