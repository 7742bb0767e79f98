"""The passive parameter update (U.1)–(U.6): the energy tank that pays every ρ_k change."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from sbw_eval.errors import ParameterError
from sbw_eval.metrics.segments import _generated_driven
from sbw_eval.stack.energy import energy_bookkeeping
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, model_arrays, simulate
from sbw_eval.stack.steering_model import (
    N_DAMP,
    N_STIFF,
    interp_coefficients,
    load_table,
    stiffness_torque,
)
from sbw_eval.stack.update import (
    UpdateParams,
    passive_change,
    passive_stiffness_target,
    spring_potential,
    tank_after_sample,
    tank_after_update,
)

ARM = {"arm_stiffness_nm_per_rad": 30.0, "arm_damping_nms_per_rad": 0.3}


def coefficients(speed_kph: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Stiffness and damping coefficients of the shipped table at a speed, ``F_sen``."""
    grid, a_full, b_full, scalars = model_arrays(load_table())
    a, b = np.zeros(N_STIFF), np.zeros(N_DAMP)
    interp_coefficients(speed_kph, grid, a_full, a)
    interp_coefficients(speed_kph, grid, b_full, b)
    return a, b, float(scalars[0])


@pytest.mark.parametrize("speed_kph", [0.0, 20.0, 35.0, 80.0, 140.0])
@pytest.mark.parametrize("theta0", [0.0, 0.3])
def test_spring_potential_is_the_integral_of_the_rendered_stiffness(speed_kph, theta0):
    a, _, _ = coefficients(speed_kph)
    for theta in (-4.0, -0.7, -1e-3, 0.0, 2e-4, 0.05, 1.4, 4.1):
        # (U.1): V(θ) = ∫_0^θ T_s dθ + ½ a_20 θ_0² (in degrees): ½ a_20 (x − x_0)² + Σ a_i F_i
        want = quad(lambda t: stiffness_torque(t, theta0, a), 0.0, theta, epsabs=1e-13)[0]
        want += 0.5 * a[N_STIFF - 1] * np.rad2deg(theta0) ** 2 * np.deg2rad(1.0)
        assert spring_potential(theta, theta0, a) == pytest.approx(want, rel=1e-9, abs=1e-12)
        assert spring_potential(theta, theta0, a) >= 0.0  # non-negative coefficients


def test_a_stiffness_step_on_a_deflected_spring_gains_at_most_the_tank():
    # a linear spring k θ deflected to θ: stepping ρ_k from 0.5 to 1 would add ½ (Δρ k) θ²
    a = np.zeros(N_STIFF)
    a[N_STIFF - 1] = 0.02  # N·m/deg: k = 1.146 N·m/rad
    theta = 1.2
    v = spring_potential(theta, 0.0, a)
    k = 0.02 * np.rad2deg(1.0)
    assert v == pytest.approx(0.5 * k * theta**2, rel=1e-12)
    wanted = 0.5 * v  # the energy the full step would inject (U.2)
    for tank in (0.0, 1e-6, 0.1 * wanted, wanted, 3.0 * wanted):
        rho = passive_stiffness_target(0.5, 1.0, v, tank)
        gained = (rho - 0.5) * v
        assert gained <= tank and gained == pytest.approx(min(tank, wanted))
        assert passive_change(0.5, rho, v, tank)
        left = tank_after_update(tank, 0.5, rho, v, capacity=10.0)
        assert left >= 0.0 and left == pytest.approx(tank - gained, abs=1e-15)
    # a fall is never limited and refills the tank, up to its capacity
    assert passive_stiffness_target(1.0, 0.4, v, 0.0) == 0.4
    assert tank_after_update(0.0, 1.0, 0.4, v, capacity=1e-3) == 1e-3
    assert tank_after_update(0.0, 1.0, 0.9, v, capacity=1.0) == pytest.approx(0.1 * v)
    # with the spring at rest any change is free
    assert passive_stiffness_target(0.3, 1.0, 0.0, 0.0) == 1.0
    # a change more than the tank holds is refused (deferred)
    assert not passive_change(0.5, 1.0, v, 0.1 * wanted)


def test_the_tank_fills_with_the_rendered_dissipation_and_never_leaves_its_bounds():
    rng = np.random.default_rng(3)
    _, b, f_sen = coefficients(35.0)
    b_sum = float(b[: N_DAMP - 1].sum())
    tank = 0.0
    for _ in range(2000):
        w = rng.normal(0.0, 3.0)
        before = tank
        tank = tank_after_sample(tank, w, 0.9, 0.8, b, b_sum, f_sen, 1e-3, 2e-3)
        assert 0.0 <= tank <= 2e-3
        assert tank >= before  # damping and friction only take energy (U.3)
    assert tank == 2e-3  # full
    # a damping law that gives energy back drains it, never below 0
    neg = -b
    for w in (5.0, -4.0, 3.0):
        tank = tank_after_sample(tank, w, 1.0, 1.0, neg, -b_sum, f_sen, 1e-3, 2e-3)
        assert tank >= 0.0
    assert tank == 0.0


@pytest.fixture(scope="module")
def wet_weave():
    t = np.arange(12_000) * 1e-3
    inp = SbwInputs(
        duration_s=12.0,
        target_angle_rad=1.4 * np.sin(2 * np.pi * 0.3 * t),
        speed_mps=35.0 / 3.6,
        mu=0.5,
    )
    return SbwConfig(**ARM), simulate(SbwConfig(**ARM), inp)


def test_every_stiffness_change_of_a_run_is_paid_by_the_tank(wet_weave):
    cfg, df = wet_weave
    a, _, _ = coefficients(35.0)
    rho_k = df["rho_k"].to_numpy()
    tank = df["update_tank_j"].to_numpy()
    sen = df["theta_sen_rad"].to_numpy()
    assert np.all(tank >= 0.0)
    changed = np.nonzero(np.diff(rho_k))[0] + 1
    assert changed.size > 50  # the update follows the wet road
    rises = 0
    for h in changed:
        injected = (rho_k[h] - rho_k[h - 1]) * spring_potential(sen[h], 0.0, a)  # (U.2)
        assert injected <= tank[h - 1], h  # (U.4)
        rises += injected > 0.0
    assert rises > 0
    # the capacity (U.5): ε times the largest stored spring energy at an update (at most
    # the largest at any sample)
    peak = max(rho_k[h] * spring_potential(sen[h], 0.0, a) for h in range(sen.size))
    assert tank.max() <= cfg.update.tank_fraction * peak * (1 + 1e-9)
    assert rho_k[-1] < 0.95  # the wet road still reaches the feel


def test_the_passive_run_generates_no_energy_where_the_unlimited_one_did(wet_weave):
    cfg, df = wet_weave
    theta, motor = df["theta_rad"].to_numpy(), df["motor_torque_nm"].to_numpy()
    rho_k = df["rho_k"].to_numpy()
    assert _generated_driven(theta, motor, rho_k / rho_k[0]) == 0.0
    # the same law with a tank as large as the spring's whole energy: ρ_k rises while
    # the spring is loaded, and the storage that follows ρ_k sees the energy it adds
    loose = replace(cfg, update=replace(cfg.update, tank_fraction=1.0))
    t = np.arange(12_000) * 1e-3
    inp = SbwInputs(duration_s=12.0, target_angle_rad=1.4 * np.sin(2 * np.pi * 0.3 * t),
                    speed_mps=35.0 / 3.6, mu=0.5)  # fmt: skip
    free = simulate(loose, inp)
    rk = free["rho_k"].to_numpy()
    th, tm = free["theta_rad"].to_numpy(), free["motor_torque_nm"].to_numpy()
    assert _generated_driven(th, tm, rk / rk[0]) > 0.0


def test_a_stiffness_step_at_rest_is_passive_for_the_scaled_storage():
    # a linear spring k θ under a sinusoid whose stiffness doubles at a zero crossing:
    # no energy is generated (the spring holds nothing then), but no single K fits both
    # (with a damping that covers the held spring's ½ k Δθ² per sample)
    t = np.arange(4000) * 1e-3
    theta = np.sin(2 * np.pi * 0.5 * t)
    damping = 0.05 * np.pi * np.cos(2 * np.pi * 0.5 * t)
    scale = np.where(t < 2.0, 1.0, 2.0)
    motor = 2.0 * scale * theta + damping
    assert _generated_driven(theta, motor, scale) == 0.0
    assert _generated_driven(theta, motor) > 0.1  # the fixed storage calls it generated
    # ... and a step while deflected is generated energy, for the scaled storage too
    scale_late = np.where(t < 2.5, 1.0, 2.0)  # θ = 1 at t = 2.5 s
    motor_late = 2.0 * scale_late * theta + damping
    assert _generated_driven(theta, motor_late, scale_late) > 0.5


def test_energy_bookkeeping_scales_the_potential():
    theta = np.array([0.0, 0.1, 0.2, 0.2])
    omega = np.zeros(4)
    fixed = energy_bookkeeping(theta, omega, k_m=2.0, inertia_kgm2=0.05, resolution_rad=1e-3)
    scaled = energy_bookkeeping(theta, omega, k_m=2.0, inertia_kgm2=0.05, resolution_rad=1e-3,
                                stiffness_scale=np.array([1.0, 1.0, 1.0, 2.0]))  # fmt: skip
    np.testing.assert_allclose(scaled.stored_j[:3], fixed.stored_j[:3])
    assert scaled.stored_j[3] == pytest.approx(2.0 * fixed.stored_j[3])
    assert scaled.generated_j > fixed.generated_j
    with pytest.raises(ParameterError, match="stiffness_scale"):
        energy_bookkeeping(theta, omega, k_m=2.0, inertia_kgm2=0.05, resolution_rad=1e-3,
                           stiffness_scale=np.ones(3))  # fmt: skip


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_bad_tank_fraction(value):
    with pytest.raises(ParameterError, match="tank_fraction"):
        UpdateParams(tank_fraction=value)


@pytest.mark.slow
def test_the_scheduled_grid_and_the_slow_1_khz_runs_of_proposed_generate_no_energy():
    # docs/rack-loop.md, "A passive update": the runs that generated 0.007-0.94 J with
    # loop_verdict = stable before the tank (250 Hz scheduled, 20-35 km/h; 1 kHz, 30-35 km/h)
    from sbw_eval.studies.rack_loop_grid import GridPoint, run_grid

    points = [
        GridPoint(controller="proposed", rate_hz=250, resolution_deg=d, speed_kph=v, surface=s,
                  scheduled=True)
        for d in (0.05, 0.1, 0.2) for v in (20.0, 25.0, 30.0, 35.0, 40.0) for s in ("dry", "wet")
    ] + [
        GridPoint(controller="proposed", rate_hz=1000, resolution_deg=d, speed_kph=v, surface=s)
        for d in (0.05, 0.1, 0.2) for v in (30.0, 35.0) for s in ("dry", "wet")
    ]  # fmt: skip
    table = run_grid(points, duration_s=8.0)
    assert (table.generated_energy_j == 0.0).all(), table[table.generated_energy_j > 0]
    assert not table.broke.any() and not table.false_stable.any()
    assert (table.max_tracking_error_deg <= 2.0).all()
    assert (table.torque_gradient_nm_per_deg > 0.0).all()


@pytest.mark.slow
def test_the_reference_loop_limits_and_fills_alike():
    # compiled = reference (filterpy, select_gamma) with the tank limiting ρ_k under load:
    # a weave from snow onto dry at 1.5 s, so that the estimate climbs (0.49 → 0.84) while
    # the wheel is deflected.  On a steady wet road the only rise is the estimate's own
    # start-up overshoot, which the load dynamics made small (0.77 → 0.85, ρ_k held 0.055
    # below it, against 0.76 → 0.90 and 0.14 with the quasi-static column)
    from sbw_eval.stack.simulate import run_reference

    t = np.arange(3000) * 1e-3
    inp = SbwInputs(duration_s=3.0, target_angle_rad=1.4 * np.sin(2 * np.pi * 0.3 * t),
                    speed_mps=35.0 / 3.6, mu=np.where(t < 1.5, 0.3, 0.85))  # fmt: skip
    cfg = SbwConfig(**ARM)
    fast, ref = simulate(cfg, inp), run_reference(cfg, inp)
    cols = [c for c in fast.columns if fast[c].dtype.kind == "f"]
    diff = (fast[cols] - ref[cols]).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()
    limited = fast["est_stiffness_ratio"] - fast["rho_k"]
    assert limited.max() > 0.1  # a rise the tank could not pay was held back
    assert fast["update_tank_j"].max() > 0.0


@pytest.mark.slow
def test_a_hands_off_snap_back_keeps_the_estimate_and_the_reference_loop_agrees():
    # (U.7), (U.8): released at 60 deg at 80 km/h, the 0.15 s snap-back is outside the load
    # model's band; the estimate is held through it and ρ_k, which could not rise back once
    # the wheel rests off centre (U.4), does not follow a collapse down
    from sbw_eval.stack.estimator import EstimatorParams
    from sbw_eval.stack.simulate import run_reference

    inp = SbwInputs(duration_s=0.8, speed_mps=80.0 / 3.6, theta_init_rad=float(np.deg2rad(60.0)))
    cfg = SbwConfig(arm_stiffness_nm_per_rad=0.0, arm_damping_nms_per_rad=0.0)
    fast, ref = simulate(cfg, inp), run_reference(cfg, inp)
    cols = [c for c in fast.columns if fast[c].dtype.kind == "f"]
    diff = (fast[cols] - ref[cols]).abs().max()
    assert diff.max() < 1e-9, diff.sort_values().tail()
    assert fast["est_stiffness_ratio"].min() > 0.75 and fast["rho_k"].min() > 0.75
    assert fast["angle_deg"].min() < -5.0  # swung through the centre, as the target does
    ungated = simulate(replace(cfg, estimator=EstimatorParams(band_limit_hz=0.0)), inp)
    # the collapse the gate removes (0.20 with the stick band of one velocity quantum,
    # 0.085 with the 0.01 rad/s band alone)
    assert ungated["est_stiffness_ratio"].min() < 0.3
    assert ungated["rho_k"].iloc[-1] < 0.35 and abs(ungated["angle_deg"].iloc[-1]) > 8.0
