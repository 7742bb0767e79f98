"""Sensor and actuator faults in the whole-vehicle kernel: transparency, effects, passivity."""

import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from envs.ego import SbwEgo
from sbw_eval.errors import ParameterError
from sbw_eval.stack import kernel as K
from sbw_eval.stack.faults import (
    HW_DROPOUT,
    MAX_DELAY_SAMPLES,
    RK_NOISE,
    ActuatorFault,
    Faults,
    SensorFault,
)
from sbw_eval.stack.kernel import CONTROLLERS
from sbw_eval.stack.passivity import MotionBounds
from sbw_eval.stack.sensors import DEG, SensorParams
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, run_reference, simulate, simulate_batch
from sbw_eval.stack.update import gamma_tables, update_step
from sbw_eval.studies.road_estimate import weave_inputs

ARM = {"arm_stiffness_nm_per_rad": 30.0, "arm_damping_nms_per_rad": 0.3}
FINE = 1e-6  # [rad] a sensor resolution far below every effect tested
AUX = SensorFault(resolution_rad=0.5 * DEG, period_samples=5)  # a 0.5 deg / 200 Hz sensor
STRICT = MotionBounds(max_rate_rad_s=15.0, max_accel_rad_s2=50.0)
"""Stricter E_F bounds under which the nominal design no longer fits the AUX sensor."""


def run(faults=None, controller="proposed-no-update", duration_s=1.0, **inputs):
    """A 35 km/h dry weave (or the given inputs) with the fixed controller: γ stays put."""
    cfg = SbwConfig(controller=controller, faults=faults or Faults(), **ARM)
    if inputs:
        return simulate(cfg, SbwInputs(duration_s=duration_s, **inputs))
    return simulate(cfg, weave_inputs(35.0, 0.85, duration_s))


def col(df, name):
    return df[name].to_numpy()


SIGNALS = {
    "hand_wheel": ("theta_rad", "theta_sen_rad"),
    "rack": ("rack_steer_rad", "rack_steer_sen_rad"),
}
"""True and measured angle of each sensor."""


# --- nominal ----------------------------------------------------------------------------
# every fault path taken, none with an effect: the kernel must not notice them
TRANSPARENT = Faults(
    hand_wheel_sensor=SensorFault(resolution_rad=SensorParams().resolution_rad, stuck_at_s=99.0),
    rack_sensor=SensorFault(stuck_at_s=99.0),
    actuators=ActuatorFault(
        torque_limit_nm=999.0, rate_limit_nm_per_s=1e9, rack_motor_lost_at_s=99.0
    ),
    seed=7,
)


def step_inputs():
    mu = np.where(np.arange(3000) < 1500, 0.85, 0.3)
    return weave_inputs(35.0, mu, 3.0)


@pytest.mark.slow
@pytest.mark.parametrize("make_inputs", [lambda: weave_inputs(35.0, 0.85, 3.0), step_inputs])
def test_nominal_and_transparent_faults_are_bit_identical_single_and_batch(make_inputs):
    inp = make_inputs()
    nominal = [SbwConfig(controller=c, **ARM) for c in CONTROLLERS]
    faulty = [SbwConfig(controller=c, faults=TRANSPARENT, **ARM) for c in CONTROLLERS]
    assert all(c.faults.is_nominal for c in nominal) and not TRANSPARENT.is_nominal
    batch_nom = simulate_batch(nominal, [inp] * len(CONTROLLERS))
    batch_flt = simulate_batch(faulty, [inp] * len(CONTROLLERS))
    for cfg_n, df_n, df_f in zip(nominal, batch_nom, batch_flt, strict=True):
        single = simulate(cfg_n, inp)
        pd.testing.assert_frame_equal(df_n, single, check_exact=True)
        pd.testing.assert_frame_equal(df_f, single, check_exact=True)
        assert df_n.attrs["diverged_at_s"] is None


def test_nominal_config_row_ignores_the_seed_and_the_inputs_carry_no_draws():
    table = SbwConfig().steering_table()
    row = SbwConfig().config_row(table)
    np.testing.assert_array_equal(row, SbwConfig(faults=Faults(seed=3)).config_row(table))
    assert row.shape == (K.N_CFG,)
    arr = weave_inputs(35.0, 0.85, 0.5).array(1e-3, Faults(seed=3))
    assert arr.shape == (500, K.N_IN)
    assert not arr[:, K.I_HW_NOISE :].any()
    cfg = SbwConfig()
    assert cfg.update_sensor() is cfg.sensor


# --- each fault's analytic effect ------------------------------------------------------
@pytest.mark.parametrize("which", ["hand_wheel", "rack"])
def test_bias_shifts_the_measured_angle_by_the_bias(which):
    f = SensorFault(resolution_rad=FINE, bias_rad=0.02)
    df = run(Faults(**{f"{which}_sensor": f}))
    true, sen = SIGNALS[which]
    err = col(df, sen) - col(df, true)
    assert np.abs(err - 0.02).max() <= 0.5 * FINE * (1 + 1e-6)


@pytest.mark.parametrize("which", ["hand_wheel", "rack"])
def test_delay_shifts_the_measured_angle_by_the_delay(which):
    d = 7
    df = run(Faults(**{f"{which}_sensor": SensorFault(resolution_rad=FINE, delay_samples=d)}))
    true, sen = SIGNALS[which]
    t, s = col(df, true), col(df, sen)
    assert np.abs(s[d:] - t[:-d]).max() <= 0.5 * FINE * (1 + 1e-6)
    assert np.abs(s[:d] - t[0]).max() <= 0.5 * FINE  # before the run: the initial angle
    assert np.abs(s[d:] - t[d:]).max() > 100 * FINE  # the shift is visible


@pytest.mark.parametrize("which", ["hand_wheel", "rack"])
def test_period_holds_for_n_samples_and_differentiates_over_the_period(which):
    n = 5
    df = run(Faults(**{f"{which}_sensor": SensorFault(resolution_rad=FINE, period_samples=n)}))
    true, sen = SIGNALS[which]
    t, s = col(df, true), col(df, sen)
    blocks_s = s.reshape(-1, n)
    assert np.all(blocks_s == blocks_s[:, :1])  # held between updates
    assert np.abs(blocks_s[:, 0] - t[::n]).max() <= 0.5 * FINE * (1 + 1e-6)
    if which == "rack":
        return
    w, g = col(df, "omega_iir_rad_s"), col(df, "gamma")[0]
    assert np.all(col(df, "gamma") == g)  # fixed controller: γ constant
    blocks_w = w.reshape(-1, n)
    assert np.all(blocks_w == blocks_w[:, :1])
    su, wu = blocks_s[:, 0], blocks_w[:, 0]
    expected = g * wu[:-1] + (1 - g) * (su[1:] - su[:-1]) / (n * 1e-3)  # (5.2b), (5.3) at N T
    np.testing.assert_allclose(wu[1:], expected, rtol=1e-9, atol=1e-9)


def test_dropout_probability_one_holds_the_first_value():
    f = Faults(hand_wheel_sensor=SensorFault(dropout_probability=1.0))
    df = run(f, duration_s=1.0, target_angle_rad=0.0, driver_torque_nm=1.0, theta_init_rad=0.3)
    first = SensorParams().resolution_rad * np.floor(0.3 / SensorParams().resolution_rad + 0.5)
    assert np.all(col(df, "theta_sen_rad") == first)
    assert np.all(col(df, "omega_iir_rad_s") == 0.0)
    assert np.ptp(col(df, "theta_rad")) > 0.1  # the wheel moved all the while


def test_dropped_updates_hold_exactly_where_the_drawn_flags_say():
    f = Faults(hand_wheel_sensor=SensorFault(resolution_rad=FINE, dropout_probability=0.3), seed=4)
    df = run(f)
    drop = f.sequences(1000)[:, HW_DROPOUT] > 0.5
    assert 0.25 < drop.mean() < 0.35
    s, t = col(df, "theta_sen_rad"), col(df, "theta_rad")
    assert np.all(s[1:][drop[1:]] == s[:-1][drop[1:]])  # lost: held
    assert np.abs(s[~drop] - t[~drop]).max() <= 0.5 * FINE * (1 + 1e-6)  # received: fresh


def test_stuck_sensor_freezes_and_its_velocity_decays():
    df = run(Faults(hand_wheel_sensor=SensorFault(stuck_at_s=0.5)))
    s, w, g = col(df, "theta_sen_rad"), col(df, "omega_iir_rad_s"), col(df, "gamma")
    assert np.all(s[500:] == s[499])
    assert np.ptp(s[:500]) > 0.0
    np.testing.assert_allclose(w[501:], g[501:] * w[500:-1], rtol=1e-12)


def test_noise_std_of_the_measured_minus_true_matches():
    std = 0.2 * DEG
    f = Faults(rack_sensor=SensorFault(resolution_rad=FINE, noise_std_rad=std), seed=11)
    df = run(f, duration_s=2.0)
    err = col(df, "rack_steer_sen_rad") - col(df, "rack_steer_rad")
    assert err.std() == pytest.approx(std, rel=0.05)
    assert abs(err.mean()) < 0.1 * std
    np.testing.assert_allclose(err, f.sequences(2000)[:, RK_NOISE], atol=0.5 * FINE * 1.001)


def test_torque_limit_caps_the_motor_torque():
    nominal = np.abs(col(run(), "motor_torque_nm")).max()
    assert nominal > 1.0
    df = run(Faults(actuators=ActuatorFault(torque_limit_nm=0.5)))
    tm = np.abs(col(df, "motor_torque_nm"))
    assert tm.max() == 0.5
    assert np.abs(col(df, "feedforward_torque_nm")).max() > 0.5  # the command asked for more


def test_rate_limit_caps_the_per_sample_change_of_the_motor_torque():
    rate = 20.0
    df = run(Faults(actuators=ActuatorFault(rate_limit_nm_per_s=rate)))
    tm = np.concatenate([[0.0], col(df, "motor_torque_nm")])  # from 0 at rest
    step = np.abs(np.diff(tm))
    assert step.max() <= rate * 1e-3 * (1 + 1e-12)
    assert step.max() == pytest.approx(rate * 1e-3)  # the limit is reached


def test_rack_motor_loss_zeroes_the_rack_motor_torque_from_that_time():
    df = run(Faults(actuators=ActuatorFault(rack_motor_lost_at_s=0.4)), duration_s=1.5)
    trm = col(df, "rack_motor_torque_nm")
    assert np.all(trm[400:] == 0.0) and np.abs(trm[:400]).max() > 1.0
    assert df.attrs["diverged_at_s"] is None


# --- the passivity-based update and a degraded sensor -----------------------------------
@pytest.fixture(scope="module")
def aux_weaves():
    out = {}
    for ctrl in ("proposed", "proposed-no-update"):
        for name, hw in (("nominal", SensorFault()), ("aux", AUX)):
            cfg = SbwConfig(
                controller=ctrl, faults=Faults(hand_wheel_sensor=hw), bounds=STRICT, **ARM
            )
            out[ctrl, name] = simulate(cfg, weave_inputs(35.0, 0.85, 4.0))
    return out


def test_update_uses_the_degraded_sensor_in_its_gamma_tables():
    cfg = SbwConfig(faults=Faults(hand_wheel_sensor=AUX))
    s = cfg.update_sensor()
    assert s.resolution_rad == 0.5 * DEG and s.sample_time_s == pytest.approx(5e-3)
    nom, aux = gamma_tables(SbwConfig().sensor), gamma_tables(s)
    assert np.all(aux[1] > nom[1])  # E_F(γ) grows with the period


def test_degraded_sensor_scales_the_update_down_and_keeps_it_passive(aux_weaves):
    nom, aux = aux_weaves["proposed", "nominal"], aux_weaves["proposed", "aux"]
    rho = ["rho_d", "rho_f", "rho_k"]
    assert (nom["update_reduced"] == 0).all()
    assert (aux["update_reduced"] > 0).mean() > 0.5  # the nominal design no longer fits
    assert (nom[rho].iloc[0] == 1.0).all() and (aux[rho].iloc[0] < 0.95).all()  # at ρ = 1
    for df in (nom, aux):
        assert (df["margin_5_33a"] >= 0).all() and (df["margin_5_35"] >= 0).all()
    # the same raw ratios: scaled down on the degraded sensor only, passive on both
    cfg = SbwConfig(bounds=STRICT, **ARM)
    base = np.array(cfg.config_row(cfg.steering_table())[K.C_BASE_BM : K.C_BASE_KM + 1])
    b_s, f_s = cfg.plant.damping_nms_per_rad, cfg.plant.friction_nm
    aux_sensor = SbwConfig(faults=Faults(hand_wheel_sensor=AUX)).update_sensor()
    sensors = {"nominal": cfg.sensor, "aux": aux_sensor}
    for raw in ([1.0, 1.0, 1.0], [1.0, 0.95, 0.98]):
        got = {}
        for name, s in sensors.items():
            got[name] = out = np.zeros(7)
            ps = np.array([b_s, f_s, s.resolution_rad, s.sample_time_s])
            update_step(np.array(raw), base, ps, *gamma_tables(s, cfg.bounds), out)
            assert out[4] >= 0 and out[5] >= 0
        np.testing.assert_array_equal(got["nominal"][:3], raw)
        assert np.all(got["aux"][:3] < np.array(raw)) and got["aux"][6] == 1.0


def test_fixed_parameter_controller_on_the_degraded_sensor_is_not_passive(aux_weaves):
    nom, aux = aux_weaves["proposed-no-update", "nominal"], aux_weaves["proposed-no-update", "aux"]
    for df in (nom, aux):  # the same nominal design: ρ = 1, γ of the nominal sensor
        assert (df[["rho_d", "rho_f", "rho_k"]] == 1.0).all().all()
    assert (aux["gamma"] == nom["gamma"].iloc[0]).all()
    assert (nom["margin_5_35"] >= 0).all()
    assert (aux["margin_5_35"] < 0).all()  # (5.35) fails on the sensor fitted


# --- draws, environment, interpreter ----------------------------------------------------
def test_draws_are_seeded_chunkable_and_independent():
    f = Faults(
        hand_wheel_sensor=SensorFault(noise_std_rad=0.01, dropout_probability=0.2),
        rack_sensor=SensorFault(noise_std_rad=0.02),
        seed=5,
    )
    whole = f.sequences(300, episode_seed=2)
    stream = f.stream(episode_seed=2)
    np.testing.assert_array_equal(np.vstack([stream.draw(120), stream.draw(180)]), whole)
    np.testing.assert_array_equal(f.sequences(300, 2), whole)
    assert not np.array_equal(f.sequences(300, 3), whole)
    assert not whole[:, 3].any()  # rack dropout off: zeros
    other = Faults(hand_wheel_sensor=f.hand_wheel_sensor, seed=5).sequences(300, 2)
    np.testing.assert_array_equal(other[:, :2], whole[:, :2])  # hand wheel's own streams


def test_ego_feeds_the_draws_and_matches_simulate():
    """Decision by decision (20 samples a call, state carried) equals one run, bit for bit."""
    faults = Faults(
        hand_wheel_sensor=SensorFault(
            noise_std_rad=0.002, dropout_probability=0.1, period_samples=2, delay_samples=3
        ),
        rack_sensor=SensorFault(noise_std_rad=0.001, period_samples=3, delay_samples=25),
        actuators=ActuatorFault(rate_limit_nm_per_s=100.0),
        seed=9,
    )
    torque = [1.0, -0.5, 0.8, 0.0, 0.3]
    inp = SbwInputs(duration_s=0.1, driver_torque_nm=np.repeat(torque, 20), speed_mps=10.0)
    ego = SbwEgo(SbwConfig(faults=faults), decision_hz=50)
    fitted = gamma_tables(ego.config.update_sensor())[1]
    np.testing.assert_array_equal(ego._arrays.ef[0], np.concatenate([fitted, fitted]))
    runs = {}
    for seed in (None, 3):
        ego.reset(speed_mps=10.0, mu=0.85, seed=seed)
        outs, draws = [], []
        for tq in torque:
            ego.advance(tq, 10.0, 0.85)
            outs.append(ego.out.copy())
            draws.append(ego._arrays.inputs[0, :, K.I_HW_NOISE :].copy())
        runs[seed] = np.vstack(outs)
        expected = inp.array(1e-3, faults, episode_seed=seed)[:, K.I_HW_NOISE :]
        np.testing.assert_array_equal(np.vstack(draws), expected)
    # the first episode uses the faults' seed alone, as simulate does: the same run
    ref = simulate_batch([ego.config], [inp])[0][list(K.OUT_NAMES)].to_numpy()
    np.testing.assert_array_equal(runs[None], ref)
    assert not np.array_equal(runs[3], ref)  # another episode seed, other draws


def test_ego_with_a_nominal_config_feeds_zeros():
    ego = SbwEgo()
    ego.reset(speed_mps=10.0, mu=0.85, seed=1)
    ego.advance(1.0, 10.0, 0.85)
    assert not ego._arrays.inputs[0, :, K.I_HW_NOISE :].any()


SCRIPT = """
import numpy as np
from sbw_eval.stack.faults import ActuatorFault, Faults, SensorFault
from sbw_eval.stack.simulate import SbwConfig, simulate
from sbw_eval.studies.road_estimate import weave_inputs
f = Faults(hand_wheel_sensor=SensorFault(period_samples=3, delay_samples=4, noise_std_rad=1e-3,
           dropout_probability=0.1, stuck_at_s=0.15), rack_sensor=SensorFault(bias_rad=0.01),
           actuators=ActuatorFault(torque_limit_nm=1.0, rate_limit_nm_per_s=50.0,
           rack_motor_lost_at_s=0.1))
df = simulate(SbwConfig(faults=f, arm_stiffness_nm_per_rad=30.0), weave_inputs(35.0, 0.85, 0.2))
np.save({out!r}, df.select_dtypes("float").to_numpy())
"""


@pytest.mark.slow
def test_compiled_and_interpreted_kernels_agree_with_faults(tmp_path):
    out = {}
    for flag in ("0", "1"):
        path = str(tmp_path / f"h{flag}.npy")
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", SCRIPT.format(out=path)], check=True, env=env)
        out[flag] = np.load(path)
    np.testing.assert_allclose(out["0"], out["1"], rtol=1e-9, atol=1e-9, equal_nan=True)


# --- validation --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: SensorFault(noise_std_rad=-0.1), "noise_std_rad"),
        (lambda: SensorFault(dropout_probability=1.5), "dropout_probability"),
        (lambda: SensorFault(delay_samples=MAX_DELAY_SAMPLES + 1), "delay_samples"),
        (lambda: SensorFault(delay_samples=-1), "delay_samples"),
        (lambda: SensorFault(period_samples=0), "period_samples"),
        (lambda: SensorFault(period_samples=2.5), "period_samples"),
        (lambda: SensorFault(resolution_rad=0.0), "resolution_rad"),
        (lambda: SensorFault(bias_rad=np.nan), "bias_rad"),
        (lambda: SensorFault(stuck_at_s=-1.0), "stuck_at_s"),
        (lambda: ActuatorFault(torque_limit_nm=0.0), "torque_limit_nm"),
        (lambda: ActuatorFault(rate_limit_nm_per_s=-5.0), "rate_limit_nm_per_s"),
        (lambda: ActuatorFault(rack_motor_lost_at_s=np.inf), "rack_motor_lost_at_s"),
        (lambda: Faults(seed=-1), "seed"),
        (lambda: Faults(hand_wheel_sensor=ActuatorFault()), "hand_wheel_sensor"),
        (lambda: Faults(actuators=SensorFault()), "actuators"),
        (lambda: SbwConfig(faults=SensorFault()), "faults"),
        (lambda: Faults().sequences(-3), "n_samples"),
    ],
)
def test_bad_fault_parameters_are_rejected_naming_the_field(make, field):
    with pytest.raises(ParameterError, match=field) as err:
        make()
    assert err.value.field == field


def test_reference_loop_rejects_faults():
    cfg = SbwConfig(faults=Faults(rack_sensor=SensorFault(bias_rad=0.01)))
    with pytest.raises(ParameterError, match="nominal sensors only") as err:
        run_reference(cfg, SbwInputs(duration_s=0.01))
    assert err.value.field == "faults"


# --- a sensor switch during the run -------------------------------------------------------
SWITCH = SensorFault(resolution_rad=0.5 * DEG, period_samples=5, from_s=2.0)
"""The hand-wheel chain falls back to the 0.5 deg / 200 Hz auxiliary sensor at 2 s."""


def test_switch_to_the_auxiliary_sensor_changes_gamma_at_the_switch():
    out = {}
    for ctrl in ("proposed", "proposed-no-update"):
        cfg = SbwConfig(controller=ctrl, faults=Faults(hand_wheel_sensor=SWITCH), **ARM)
        out[ctrl] = simulate(cfg, weave_inputs(35.0, 0.85, 4.0))
    df = out["proposed"]
    t = df["time_s"].to_numpy()
    changes = t[np.flatnonzero(np.diff(df["gamma"].to_numpy())) + 1]
    np.testing.assert_allclose(changes, [2.0])  # the update refits γ at the switch only
    assert df["gamma"].iloc[0] == pytest.approx(0.92) and df["gamma"].iloc[-1] == pytest.approx(
        0.85
    )
    # the sensed angle moves in 0.1 deg steps before, 0.5 deg after, held 5 samples
    steps = np.abs(np.diff(df["theta_sen_rad"].to_numpy())) / DEG
    before, after = steps[:1999], steps[2000:]
    assert np.all(np.isclose(before % 0.1, 0.0, atol=1e-6) | np.isclose(before % 0.1, 0.1))
    assert set(np.round(after[after > 0], 3)) <= {0.5, 1.0, 1.5, 2.0}
    assert (np.diff(df["theta_sen_rad"].to_numpy()[2001:]) != 0).mean() <= 0.2 + 1e-9
    # the fixed design keeps its γ; its margins switch to the sensor fitted
    fixed = out["proposed-no-update"]
    assert (fixed["gamma"] == 0.92).all()
    m = fixed["margin_5_35"].to_numpy()
    assert m[1999] != m[2000] and np.all(m[:2000] == m[0]) and np.all(m[2000:] == m[2000])
    nominal = SbwConfig(controller="proposed", **ARM)
    ref = simulate(nominal, weave_inputs(35.0, 0.85, 4.0))
    cols = ["theta_rad", "theta_sen_rad", "gamma", "motor_torque_nm"]
    np.testing.assert_array_equal(df[cols].to_numpy()[:2000], ref[cols].to_numpy()[:2000])


def test_switch_is_the_same_decision_by_decision():
    """The switch at 2 s falls on the first sample of a 20-sample decision."""
    cfg = SbwConfig(faults=Faults(hand_wheel_sensor=SWITCH, rack_sensor=SWITCH))
    torque = 0.6 * np.sin(2 * np.pi * 0.5 * np.arange(150) * 0.02)
    inp = SbwInputs(duration_s=3.0, driver_torque_nm=np.repeat(torque, 20), speed_mps=10.0)
    ego = SbwEgo(cfg, decision_hz=50)
    ref = simulate_batch([ego.config], [inp])[0][list(K.OUT_NAMES)].to_numpy()
    ego.reset(speed_mps=10.0, mu=0.85)
    outs = []
    for tq in torque:
        ego.advance(float(tq), 10.0, 0.85)
        outs.append(ego.out.copy())
    got = np.vstack(outs)
    np.testing.assert_array_equal(got, ref)
    assert got[1999, K.O_GAMMA] != got[2000, K.O_GAMMA]
