"""The whole-vehicle loop: compiled kernel against the reference, road-to-hand acceptance."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.kernel import CONTROLLERS
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, run_reference, simulate, simulate_batch
from sbw_eval.studies.road_estimate import run_estimate

ARM = {"arm_stiffness_nm_per_rad": 30.0, "arm_damping_nms_per_rad": 0.3}
# hand-wheel amplitude of a 0.3 g weave (linear bicycle, ratio 15): 35 km/h, 80 km/h
AMPLITUDE_RAD = {35.0: 1.4, 80.0: 0.37}


def weave(duration_s, amp_rad, speed_kph, mu, freq_hz=0.3, **extra):
    t = np.arange(round(duration_s * 1000)) * 1e-3
    return SbwInputs(
        duration_s=duration_s,
        target_angle_rad=amp_rad * np.sin(2 * np.pi * freq_hz * t),
        speed_mps=speed_kph / 3.6,
        mu=mu,
        **extra,
    )


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_compiled_kernel_reproduces_the_reference_loop(controller):
    cfg = SbwConfig(controller=controller, **ARM)
    inp = weave(2.0, 1.0, 35.0, 0.85, freq_hz=0.5)
    fast = simulate(cfg, inp)
    ref = run_reference(cfg, inp)
    cols = [c for c in fast.columns if fast[c].dtype.kind == "f"]
    # same per-sample functions; the estimator differs only by the rounding of filterpy's
    # matrix products (~1e-15), far below one sensor count, so the histories coincide
    diff = (fast[cols] - ref[cols]).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()


@pytest.mark.slow
def test_batch_equals_single_runs():
    cfgs = [SbwConfig(controller=c, **ARM) for c in ("proposed", "rack-force")]
    inps = [weave(1.0, 0.5, 50.0, 0.85), weave(1.0, 0.8, 30.0, 0.5)]
    batch = simulate_batch(cfgs, inps)
    for cfg, inp, df in zip(cfgs, inps, batch, strict=True):
        pd.testing.assert_frame_equal(df, simulate(cfg, inp))


@pytest.fixture(scope="module")
def weaves():
    out = {}
    for v, amp in AMPLITUDE_RAD.items():
        for mu in (0.85, 0.5):
            out[v, mu] = simulate(SbwConfig(**ARM), weave(20.0, amp, v, mu))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("speed_kph", [35.0, 80.0])
def test_estimate_ends_within_ten_percent_of_truth_and_wet_reads_lower(weaves, speed_kph):
    final = {}
    for mu in (0.85, 0.5):
        df = weaves[speed_kph, mu]
        assert df["ay_mps2"].abs().max() > 0.24 * 9.81  # the manoeuvre excites the tyre (~0.25 g)
        est, truth = df["est_stiffness_ratio"].iloc[-1], df["true_stiffness_ratio"].iloc[-1]
        assert abs(est - truth) <= 0.1 * truth
        final[mu] = est
    assert final[0.5] < final[0.85] - 0.05


def test_every_applied_update_is_passive(weaves):
    for df in weaves.values():
        moving = df["speed_mps"] * 3.6 >= 10.0
        assert (df.loc[moving, "margin_5_33a"] >= 0).all()
        assert (df.loc[moving, "margin_5_35"] >= 0).all()
        assert df["gamma"].between(0.85, 0.95).all()
        assert df[["rho_d", "rho_f", "rho_k"]].le(1.0).all().all()


@pytest.mark.slow
@pytest.mark.parametrize(
    "after, drop",
    [("wet", 0.07), ("snow", 0.25)],
)
def test_friction_step_from_dry_reconverges_and_the_time_is_reported(after, drop):
    res = run_estimate(after, 35.0, duration_s=40.0, step_from="dry").to_dict()
    # the estimate falls with the road and ends within ±10 % of the windowed truth …
    assert res["stiffness_ratio_before_step"] - res["estimated_stiffness_ratio"] > drop
    est, truth = res["estimated_stiffness_ratio"], res["true_stiffness_ratio"]
    assert abs(est - truth) <= 0.1 * truth
    # … and the times are reported: back inside the band, and 90 % of its change made
    assert res["reconvergence_time_s"] is not None and res["reconvergence_time_s"] < 15.0
    assert res["tracking_90_time_s"] is not None and res["tracking_90_time_s"] < 20.0
    if after == "snow":  # a large step leaves the band first, then re-enters it
        assert res["reconvergence_time_s"] > 1.0


@pytest.mark.slow
@pytest.mark.parametrize(
    "surface, speed_kph, weave_hz",
    [("snow", 120.0, 0.3), ("wet", 20.0, 0.5), ("dry", 80.0, 1.0)],
)
def test_the_cells_the_tyre_states_and_the_stick_band_mend(surface, speed_kph, weave_hz):
    """Cells that missed before (4.12t), (4.12s): +8.9, +4.9 and −9.4 % → within 3 %.

    Snow at 120 km/h and wet at 20 km/h put a large share of the tyre's load in phase
    with θ̇ and sgn θ̇ (the tyre states take it); at 1 Hz and 80 km/h the rack sticks
    at every turning point (the stick band leaves it out).  The rack's damping and
    friction stay at their values, so the rendering stays nominal (SPEC 3.9).
    """
    res = run_estimate(surface, speed_kph, 30.0, weave_hz=weave_hz)
    out = res.to_dict()
    assert abs(out["relative_error"]) <= 0.03
    df = res.history
    assert (df["est_damping_nms_per_rad"] - 0.3).abs().max() < 1e-3
    assert (df["est_friction_nm"] - 2.0).abs().max() < 1e-3
    # the rendering stays nominal: ρ_d 0.99999 on snow at 120 km/h, 0.3 Hz (the rack's
    # share of the damping sum moves by 4e-6 N·m·s/rad)
    assert out["rho_d_final"] == pytest.approx(1.0, abs=1e-4)
    assert out["rho_f_final"] == pytest.approx(1.0, abs=1e-4)


def test_ice_with_large_steering_goes_light_without_diverging():
    dry = simulate(SbwConfig(**ARM), weave(10.0, 1.2, 50.0, 0.85))
    ice = simulate(SbwConfig(**ARM), weave(10.0, 1.2, 50.0, 0.1))
    assert ice.attrs["diverged_at_s"] is None and dry.attrs["diverged_at_s"] is None
    fz_front = 1600 * 9.81 * 1.6 / 2.8
    assert ice["fy_front_n"].abs().max() == pytest.approx(0.1 * fz_front, rel=0.02)  # saturated
    assert ice["rack_load_nm"].abs().max() < 0.3 * dry["rack_load_nm"].abs().max()
    # once the estimator runs: the weave's start from rest at full rate is outside the load
    # model's band, so for its first window both render the nominal road (U.7), (U.8)
    late = ice["time_s"] >= 1.0
    assert ice["motor_torque_nm"][late].abs().max() < dry["motor_torque_nm"][late].abs().max()
    signals = ice.drop(columns=["true_stiffness_ratio"]).select_dtypes("number")
    assert np.isfinite(signals.to_numpy()).all()


def test_curb_strike_reaches_the_hand_wheel_through_the_virtual_spring():
    n = 3000
    dist = np.zeros(n)
    t = np.arange(n) * 1e-3
    pulse = (t >= 1.0) & (t < 1.03)
    dist[pulse] = 150.0 * np.sin(np.pi * (t[pulse] - 1.0) / 0.03)
    df = simulate(SbwConfig(**ARM), weave(3.0, 0.2, 50.0, 0.85, rack_disturbance_nm=dist))
    quiet = df.loc[df["time_s"] < 0.95, "virtual_spring_torque_nm"].abs().max()
    strike = (
        df.loc[(df["time_s"] >= 1.0) & (df["time_s"] < 1.2), "virtual_spring_torque_nm"].abs().max()
    )
    assert quiet == 0.0
    assert strike > 0.05


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"driver_torque_nm": np.nan}, "driver_torque_nm"),
        ({"mu": 0.0}, "mu"),
        ({"mu": -0.3}, "mu"),
        ({"mu": 2.0}, "mu"),
        ({"mu": np.inf}, "mu"),
        ({"speed_mps": -1.0}, "speed_mps"),
        ({"duration_s": 0.0}, "duration_s"),
        ({"driver_torque_nm": np.zeros(7)}, "driver_torque_nm"),
    ],
)
def test_bad_inputs_are_rejected_before_any_simulation(kwargs, field):
    base = {"duration_s": 1.0}
    base.update(kwargs)
    with pytest.raises(ParameterError, match=field):
        simulate(SbwConfig(), SbwInputs(**base))


def test_unknown_controller_is_rejected():
    with pytest.raises(ParameterError, match="controller"):
        SbwConfig(controller="magic")


@pytest.mark.slow
def test_reference_loop_passes_the_acceptance_checks_too():
    """The Python/filterpy path on the same acceptance checks (shorter runs: it is slow)."""
    ends = {}
    for mu in (0.85, 0.5):
        df = run_reference(SbwConfig(**ARM), weave(12.0, AMPLITUDE_RAD[35.0], 35.0, mu))
        est, truth = df["est_stiffness_ratio"].iloc[-1], df["true_stiffness_ratio"].iloc[-1]
        assert abs(est - truth) <= 0.1 * truth
        assert (df["margin_5_33a"] >= 0).all() and (df["margin_5_35"] >= 0).all()
        ends[mu] = est
    assert ends[0.5] < ends[0.85] - 0.05
    ice = run_reference(SbwConfig(**ARM), weave(5.0, 1.2, 50.0, 0.1))
    dry = run_reference(SbwConfig(**ARM), weave(5.0, 1.2, 50.0, 0.85))
    assert ice.attrs["diverged_at_s"] is None
    assert ice["rack_load_nm"].abs().max() < 0.3 * dry["rack_load_nm"].abs().max()


@pytest.mark.slow
def test_reference_loop_shows_the_same_feel_ranking_on_gravel():
    from sbw_eval.studies.compare_feel import run_compare_feel

    d = run_compare_feel("gravel", duration_s=10.0, engine="reference")
    grads = [v["torque_gradient_nm_per_deg"] for v in d.values()]
    assert max(grads) <= 1.1 * min(grads)
    p = d["proposed"]["hf_torque_rms_nm"]
    assert p < d["rack-force"]["hf_torque_rms_nm"] and p < d["position-error"]["hf_torque_rms_nm"]


@pytest.mark.slow
def test_kernel_state_carries_over_between_calls():
    """Two calls of 1 s with the state carried equal one call of 2 s, bit for bit."""
    from sbw_eval.stack import kernel as K
    from sbw_eval.stack.simulate import model_arrays
    from sbw_eval.stack.update import gamma_tables

    cfg = SbwConfig(**ARM)
    table = cfg.steering_table()
    inp = weave(2.0, 1.0, 35.0, 0.85).array(1e-3)[None]
    grid, a, b, sc = model_arrays(table)
    row = cfg.config_row(table)[None]
    g, ef, effd = gamma_tables(cfg.sensor, cfg.bounds)
    tabs = {"grid_kph": grid, "a_table": a, "b_table": b, "model_scalars": sc, "gammas": g,
            "ef": ef[None], "effd": effd[None]}  # fmt: skip

    def call(inputs: np.ndarray, state: np.ndarray, out: np.ndarray) -> None:
        K.run_sbw(*K.KernelArrays(cfg=row, inputs=inputs, state=state, out=out, **tabs))

    def fresh():
        st = np.zeros((1, K.N_KSTATE))
        K.init_state(row, np.zeros(1), inp[:, 0, K.I_SPEED].copy(), g, ef[None], effd[None], st)
        return st

    whole = np.zeros((1, 2000, K.N_OUT))
    st = fresh()
    call(inp, st, whole)
    parts = np.zeros((1, 2000, K.N_OUT))
    st2 = fresh()
    for lo in (0, 1000):
        chunk = np.zeros((1, 1000, K.N_OUT))
        call(np.ascontiguousarray(inp[:, lo : lo + 1000]), st2, chunk)
        parts[:, lo : lo + 1000] = chunk
    np.testing.assert_array_equal(parts, whole)
    np.testing.assert_array_equal(st2, st)


@pytest.mark.slow
def test_reference_loop_passes_the_remaining_acceptance_checks():
    """80 km/h, a friction step and the curb strike on the Python/filterpy path (short runs)."""
    ends = {}
    for mu in (0.85, 0.5):
        df = run_reference(SbwConfig(**ARM), weave(12.0, AMPLITUDE_RAD[80.0], 80.0, mu))
        est, truth = df["est_stiffness_ratio"].iloc[-1], df["true_stiffness_ratio"].iloc[-1]
        assert abs(est - truth) <= 0.1 * truth
        ends[mu] = est
    assert ends[0.5] < ends[0.85] - 0.05
    n = 24000
    mu_path = np.where(np.arange(n) < n // 2, 0.85, 0.3)  # dry → snow at 12 s
    df = run_reference(SbwConfig(**ARM), weave(24.0, AMPLITUDE_RAD[35.0], 35.0, mu_path))
    after = df[df["time_s"] >= 12.0]
    err = (after["est_stiffness_ratio"] - after["true_stiffness_ratio"]).abs()
    assert (err <= 0.1 * after["true_stiffness_ratio"]).iloc[-2000:].all()  # re-converged
    dist = np.zeros(3000)
    t = np.arange(3000) * 1e-3
    pulse = (t >= 1.0) & (t < 1.03)
    dist[pulse] = 150.0 * np.sin(np.pi * (t[pulse] - 1.0) / 0.03)
    curb = run_reference(SbwConfig(**ARM), weave(3.0, 0.2, 50.0, 0.85, rack_disturbance_nm=dist))
    strike = curb.loc[(curb["time_s"] >= 1.0) & (curb["time_s"] < 1.2), "virtual_spring_torque_nm"]
    assert strike.abs().max() > 0.05


def weave_then_straight(weave_s, straight_s, amp_rad, speed_kph, mu):
    """A weave at 0.5 Hz stopped at the centre, then the wheel held there."""
    inp = weave(weave_s + straight_s, amp_rad, speed_kph, mu, freq_hz=0.5)
    target = np.array(inp.target_angle_rad)
    target[round(weave_s * 1000) :] = 0.0
    return SbwInputs(duration_s=inp.duration_s, target_angle_rad=target,
                     speed_mps=inp.speed_mps, mu=mu)  # fmt: skip


@pytest.mark.slow
def test_the_excitation_gate_holds_estimate_and_rendering_alike_in_both_loops():
    """Compiled = reference across the gate; closed, the estimate and the ρ's do not move."""
    cfg = SbwConfig(**ARM)
    inp = weave_then_straight(2.0, 2.0, 0.06, 35.0, 0.5)
    fast = simulate(cfg, inp)
    ref = run_reference(cfg, inp)
    cols = [c for c in fast.columns if fast[c].dtype.kind == "f"]
    diff = (fast[cols] - ref[cols]).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()
    closed = fast["est_excitation_rad"].to_numpy() < cfg.estimator.excitation_threshold_rad
    assert closed[-500:].all() and not closed[1000:2000].any()
    first = int(np.argmax(closed & (fast["time_s"].to_numpy() > 2.0)))
    for col in ("est_stiffness_ratio", "est_damping_nms_per_rad", "rho_d", "rho_k", "gamma"):
        held = fast[col].to_numpy()[first:]
        assert np.all(held == held[0]), col


def test_a_held_update_renders_the_nominal_design_whatever_the_road():
    cfg = SbwConfig(**ARM)
    held = replace(cfg, update=replace(cfg.update, hold=True))
    inp = weave(3.0, 1.0, 35.0, 0.3)
    free, fixed = simulate(cfg, inp), simulate(held, inp)
    assert free["rho_k"].iloc[-1] < 0.95  # the snow is carried into the feel ...
    first = fixed.iloc[0]
    for col in ("rho_d", "rho_f", "rho_k", "gamma", "margin_5_33a", "margin_5_35"):
        assert np.all(fixed[col] == first[col]), col  # ... but not while the update is held
    assert first["rho_d"] == first["rho_f"] == first["rho_k"] == 1.0
    assert fixed["est_stiffness_ratio"].iloc[-1] < 0.95  # the estimator still runs
