import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.tyre import linear_tyre_forces_tan
from sbw_eval.stack.vehicle import (
    N_OUT,
    N_STATE,
    O_FY_FRONT,
    O_RACK_LOAD,
    OUT_NAMES,
    S_R,
    S_VY,
    STATE_NAMES,
    VehicleParams,
    curb_strike_torque,
    gravel_torque_sequence,
    simulate_vehicle,
    vehicle_step,
)

P = VehicleParams()


def settle(delta, speed, mu=0.85, duration_s=8.0, **kwargs):
    n = round(duration_s / 1e-3)
    return simulate_vehicle(np.full(n, delta), speed, mu, **kwargs)


def test_default_parameters_are_the_documented_car():
    assert P.wheelbase_m == pytest.approx(2.8)
    fzf, fzr = P.static_axle_loads_n()
    assert fzf + fzr == pytest.approx(1600 * 9.81)
    assert fzf == pytest.approx(1600 * 9.81 * 1.6 / 2.8)
    assert P.understeer_gradient_rad_s2_per_m() == pytest.approx(
        1600 / 2.8 * (1.6 / 120e3 - 1.2 / 140e3)
    )
    assert P.steering_ratio == 15.0
    assert P.as_array().shape == (15,)


@pytest.mark.slow
@pytest.mark.parametrize("speed", [5.0, 10.0, 20.0, 30.0])
def test_steady_state_yaw_rate_gain_matches_linear_bicycle(speed):
    delta = 0.002
    df = settle(delta, speed)
    r = df["yaw_rate_rad_s"].to_numpy()
    assert np.ptp(r[-1000:]) < 1e-4 * abs(r[-1])  # settled
    assert r[-1] / delta == pytest.approx(P.linear_yaw_rate_gain(speed), rel=0.02)


@pytest.mark.slow
def test_linear_tyre_can_be_swapped_in_and_matches_the_linear_gain_tighter():
    delta, speed = 0.002, 30.0
    r_lin = settle(delta, speed, tyre=linear_tyre_forces_tan)["yaw_rate_rad_s"].iloc[-1]
    r_brush = settle(delta, speed)["yaw_rate_rad_s"].iloc[-1]
    gain = P.linear_yaw_rate_gain(speed)
    assert r_lin / delta == pytest.approx(gain, rel=1e-3)
    assert abs(r_lin / delta - gain) < abs(r_brush / delta - gain)


@pytest.mark.slow  # simulate_vehicle compiles the closure-built run_vehicle (~7 s, not cached)
def test_steady_state_rack_load_is_total_trail_times_front_force_over_ratio():
    delta, speed = 0.002, 20.0
    last = settle(delta, speed).iloc[-1]
    m, a, b, ell = P.mass_kg, P.cg_to_front_m, P.cg_to_rear_m, P.wheelbase_m
    ay = speed * last["yaw_rate_rad_s"]
    fyf = m * b / ell * ay / np.cos(delta)
    assert last["fy_front_n"] == pytest.approx(fyf, rel=1e-3)
    assert last["fy_rear_n"] == pytest.approx(m * a / ell * ay, rel=1e-3)
    # small slip: t_p ≈ t_0, so T = (t_m + t_0) F_yf / N, positive for a left turn
    expected = (P.mechanical_trail_m + P.pneumatic_trail_m) * fyf / P.steering_ratio
    assert last["rack_load_nm"] > 0
    assert last["rack_load_nm"] == pytest.approx(expected, rel=0.02)
    assert last["rack_load_nm"] == pytest.approx(
        (P.mechanical_trail_m * last["fy_front_n"] - last["mz_front_nm"]) / P.steering_ratio
    )


@pytest.mark.slow  # simulate_vehicle compiles the closure-built run_vehicle (~7 s, not cached)
def test_wheel_goes_light_on_ice():
    # same steer, 20 m/s: lateral acceleration barely drops, the rack load collapses
    dry = settle(0.0078, 20.0, mu=0.85).iloc[-1]
    ice = settle(0.0078, 20.0, mu=0.1).iloc[-1]
    assert ice["ay_mps2"] > 0.85 * dry["ay_mps2"]
    assert ice["rack_load_nm"] < 0.65 * dry["rack_load_nm"]
    trail_dry = P.steering_ratio * dry["rack_load_nm"] / dry["fy_front_n"]
    trail_ice = P.steering_ratio * ice["rack_load_nm"] / ice["fy_front_n"]
    assert trail_ice < 0.75 * trail_dry
    assert abs(ice["fy_front_n"]) <= 0.1 * P.static_axle_loads_n()[0]


@pytest.mark.slow  # compiles the closure-built vehicle_step (~4 s, not cached)
def test_standstill_steps_are_finite_and_load_free():
    state = np.array([1.0, 2.0, 0.3, 0.5, 0.2])  # moving state, then the car stands still
    p = P.as_array()
    with np.errstate(all="raise"), warnings.catch_warnings():
        warnings.simplefilter("error")
        for delta in (0.0, 0.4, -0.6):
            x = state.copy()
            for _ in range(500):
                x, out = vehicle_step(x, delta, 0.0, 0.85, 1e-3, p)
                assert np.all(np.isfinite(x)) and np.all(np.isfinite(out))
            assert out.shape == (N_OUT,)
            assert x[:3] == pytest.approx(state[:3], abs=0.02)  # pose barely moves
            assert abs(x[S_VY]) < 1e-8 and abs(x[S_R]) < 1e-8
            assert out[O_FY_FRONT] == 0.0 and out[O_RACK_LOAD] == 0.0
    # the input state is not modified
    assert np.array_equal(state, [1.0, 2.0, 0.3, 0.5, 0.2])


@pytest.mark.slow  # simulate_vehicle compiles the closure-built run_vehicle (~7 s, not cached)
def test_standstill_history_through_the_runner():
    df = simulate_vehicle(np.linspace(0.0, 0.5, 2000), 0.0, 0.85)
    assert np.all(np.isfinite(df.to_numpy()))
    assert np.all(df["rack_load_nm"] == 0.0)
    assert np.all(df[["x_m", "y_m", "psi_rad"]].to_numpy() == 0.0)


@pytest.mark.slow  # simulate_vehicle compiles the closure-built run_vehicle (~7 s, not cached)
def test_pull_away_from_standstill_is_smooth_through_the_blend():
    n = 6000
    speed = np.linspace(0.0, 6.0, n)
    df = simulate_vehicle(np.full(n, 0.05), speed, 0.85)
    assert np.all(np.isfinite(df.to_numpy()))
    w = df["dynamic_weight"].to_numpy()
    assert w[0] == 0.0 and w[-1] == 1.0
    for col in ("vy_mps", "yaw_rate_rad_s", "rack_load_nm", "fy_front_n"):
        jumps = np.abs(np.diff(df[col].to_numpy()))
        assert jumps.max() < 0.01 * np.abs(df[col]).max() + 1e-12, col
    # kinematic at low speed: r = v tan(δ)/L
    k = 800  # 0.8 m/s
    assert df["yaw_rate_rad_s"].iloc[k] == pytest.approx(
        speed[k] * np.tan(0.05) / P.wheelbase_m, rel=0.05
    )


@pytest.mark.slow  # simulate_vehicle compiles the closure-built run_vehicle (~7 s, not cached)
def test_result_converges_with_substep_length():
    t = np.arange(3000) * 1e-3
    delta = 0.03 * np.sin(2 * np.pi * 0.5 * t)
    coarse = simulate_vehicle(delta, 15.0, 0.5)
    fine = simulate_vehicle(delta, 15.0, 0.5, params=VehicleParams(max_substep_s=1e-4))
    np.testing.assert_allclose(coarse["yaw_rate_rad_s"], fine["yaw_rate_rad_s"], atol=1e-6)
    # one call of 10 ms equals ten of 1 ms (same sub-steps)
    p = P.as_array()
    x10, _ = vehicle_step(np.zeros(N_STATE), 0.02, 15.0, 0.85, 1e-2, p)
    x1 = np.zeros(N_STATE)
    for _ in range(10):
        x1, _ = vehicle_step(x1, 0.02, 15.0, 0.85, 1e-3, p)
    np.testing.assert_allclose(x10, x1, rtol=1e-12, atol=1e-15)


@pytest.mark.slow  # simulate_vehicle compiles the closure-built run_vehicle (~7 s, not cached)
def test_table_columns():
    df = simulate_vehicle(np.zeros(5), 10.0, 0.85)
    assert list(df.columns) == ["time_s", "delta_rad", "speed_mps", "mu", *STATE_NAMES, *OUT_NAMES]
    assert df["time_s"].iloc[0] == pytest.approx(1e-3)


SCRIPT = """
import numpy as np
from sbw_eval.stack.vehicle import simulate_vehicle
t = np.arange(3000) * 1e-3
delta = 0.05 * np.sin(2 * np.pi * 0.4 * t)
speed = np.clip(t * 8.0, 0.0, 20.0)
mu = np.where(t < 1.5, 0.85, 0.1)
np.save("{out}", simulate_vehicle(delta, speed, mu).to_numpy())
"""


@pytest.mark.slow
def test_uncompiled_functions_give_the_same_history_as_the_compiled_kernel(tmp_path):
    out = {}
    for flag in ("0", "1"):
        path = tmp_path / f"v{flag}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", SCRIPT.format(out=path)], check=True, env=env)
        out[flag] = np.load(path)
    np.testing.assert_allclose(out["0"], out["1"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mass_kg": -1600.0}, "mass_kg"),
        ({"mass_kg": float("nan")}, "mass_kg"),
        ({"yaw_inertia_kgm2": 0.0}, "yaw_inertia_kgm2"),
        ({"cg_to_front_m": float("inf")}, "cg_to_front_m"),
        ({"cornering_stiffness_rear_n_per_rad": -1.0}, "cornering_stiffness_rear_n_per_rad"),
        ({"mechanical_trail_m": -0.01}, "mechanical_trail_m"),
        ({"pneumatic_trail_m": float("nan")}, "pneumatic_trail_m"),
        ({"steering_ratio": 0.0}, "steering_ratio"),
        ({"kinematic_speed_high_mps": 0.5}, "kinematic_speed_high_mps"),
        ({"max_substep_s": 0.0}, "max_substep_s"),
        ({"mass_kg": "heavy"}, "mass_kg"),
    ],
)
def test_bad_vehicle_parameters_raise_naming_the_field(kwargs, field):
    with pytest.raises(ParameterError) as info:
        VehicleParams(**kwargs)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ({"mu": 0.0}, "mu"),
        ({"mu": -0.3}, "mu"),
        ({"mu": float("nan")}, "mu"),
        ({"mu": np.array([0.85, 0.85, 0.0])}, "mu"),
        ({"speed_mps": -1.0}, "speed_mps"),
        ({"speed_mps": np.ones(4)}, "speed_mps"),
        ({"delta_rad": [0.0, float("nan"), 0.0]}, "delta_rad"),
        ({"delta_rad": [0.0, 1.6, 0.0]}, "delta_rad"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"initial_state": np.zeros(4)}, "initial_state"),
    ],
)
def test_bad_simulation_inputs_raise_naming_the_field(args, field):
    call = {"delta_rad": np.zeros(3), "speed_mps": 10.0, "mu": 0.85}
    call.update(args)
    with pytest.raises(ParameterError) as info:
        simulate_vehicle(call.pop("delta_rad"), call.pop("speed_mps"), call.pop("mu"), **call)
    assert info.value.field == field


def test_curb_strike_is_a_half_sine_impulse():
    t = np.arange(0.0, 1.0, 1e-5)
    tau = np.array([curb_strike_torque(float(s), 0.3, 4.0, 0.05) for s in t])
    assert np.all(tau[t < 0.3] == 0.0) and np.all(tau[t > 0.35 + 1e-9] == 0.0)
    assert tau.max() == pytest.approx(4.0, rel=1e-6)
    assert t[int(np.argmax(tau))] == pytest.approx(0.325, abs=2e-5)
    assert np.sum(tau) * 1e-5 == pytest.approx(2 * 4.0 * 0.05 / np.pi, rel=1e-3)
    assert curb_strike_torque(0.31, 0.3, -2.0, 0.05) < 0.0
    assert curb_strike_torque(0.31, 0.3, 2.0, 0.0) == 0.0


def test_gravel_is_deterministic_from_the_seed_and_uses_no_global_state():
    a = gravel_torque_sequence(5000, rms_nm=0.4, rng=123)
    np.random.seed(0)  # noqa: NPY002  (global state must not matter)
    b = gravel_torque_sequence(5000, rms_nm=0.4, rng=123)
    np.testing.assert_array_equal(a, b)
    c = gravel_torque_sequence(5000, rms_nm=0.4, rng=np.random.default_rng(123))
    np.testing.assert_array_equal(a, c)
    d = gravel_torque_sequence(5000, rms_nm=0.4, rng=124)
    assert not np.allclose(a, d)
    gen = np.random.default_rng(7)
    e1 = gravel_torque_sequence(1000, rms_nm=0.4, rng=gen)
    e2 = gravel_torque_sequence(1000, rms_nm=0.4, rng=gen)  # generator advanced
    assert not np.allclose(e1, e2)


def test_gravel_has_the_requested_rms_and_band():
    x = gravel_torque_sequence(2**16, rms_nm=0.4, rng=1)
    assert x.shape == (2**16,)
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.4, rel=1e-12)
    freq = np.fft.rfftfreq(x.size, 1e-3)
    power = np.abs(np.fft.rfft(x)) ** 2
    share = power / power.sum()
    assert share[(freq >= 5.0) & (freq <= 50.0)].sum() > 0.85  # Butterworth skirts
    assert share[(freq >= 3.0) & (freq <= 70.0)].sum() > 0.98
    assert share[freq < 1.0].sum() < 1e-4
    assert share[freq > 150.0].sum() < 1e-3
    assert np.all(gravel_torque_sequence(10, rms_nm=0.0, rng=1) == 0.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"band_hz": (5.0, 600.0)}, "band_hz"),
        ({"band_hz": (50.0, 5.0)}, "band_hz"),
        ({"band_hz": (0.0, 50.0)}, "band_hz"),
        ({"rms_nm": -0.1}, "rms_nm"),
        ({"rng": 1.5}, "rng"),
        ({"rng": None}, "rng"),
        ({"order": 0}, "order"),
        ({"sample_time_s": float("nan")}, "sample_time_s"),
    ],
)
def test_bad_gravel_inputs_raise_naming_the_field(kwargs, field):
    call = {"rms_nm": 0.4, "rng": 1}
    call.update(kwargs)
    with pytest.raises(ParameterError) as info:
        gravel_torque_sequence(100, **call)
    assert info.value.field == field


def _phase_deg(signal, reference, t, f):
    z = np.exp(-2j * np.pi * f * t)
    return float(np.angle(np.sum(signal * z) / np.sum(reference * z), deg=True))


@pytest.mark.parametrize("speed", [10.0, 30.0])
def test_relaxation_lags_the_force_behind_the_slip_by_sigma_over_v(speed):
    # a small 2 Hz steer: the front force lags the geometric slip by about atan(ω σ / v)
    f = 2.0
    t = np.arange(6000) * 1e-3
    df = simulate_vehicle(0.005 * np.sin(2 * np.pi * f * t), speed, 0.85)
    late = t >= 2.0
    lag = _phase_deg(-df["fy_front_n"].to_numpy()[late], df["alpha_front_rad"].to_numpy()[late],
                     t[late], f)  # fmt: skip
    expected = -np.rad2deg(np.arctan(2 * np.pi * f * P.relaxation_length_m / speed))
    assert lag == pytest.approx(expected, abs=2.0)
    no_lag = VehicleParams(relaxation_length_m=0.0)
    instant = simulate_vehicle(0.005 * np.sin(2 * np.pi * f * t), speed, 0.85, params=no_lag)
    lag0 = _phase_deg(-instant["fy_front_n"].to_numpy()[late],
                      instant["alpha_front_rad"].to_numpy()[late], t[late], f)  # fmt: skip
    assert abs(lag0) < 0.5


def test_relaxation_does_not_change_the_steady_state():
    a = settle(0.02, 20.0).iloc[-1]
    b = settle(0.02, 20.0, params=VehicleParams(relaxation_length_m=0.0)).iloc[-1]
    assert a["rack_load_nm"] == pytest.approx(b["rack_load_nm"], rel=1e-4)
    assert a["yaw_rate_rad_s"] == pytest.approx(b["yaw_rate_rad_s"], rel=1e-4)
