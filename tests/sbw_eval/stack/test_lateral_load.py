import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.lateral_load import (
    NOMINAL_FRICTION,
    LateralLoadModel,
    lateral_stiffness,
)
from sbw_eval.stack.vehicle import VehicleParams


def direct_bicycle_rack_stiffness(p: VehicleParams, speed: float) -> float:
    """Rack-steer load per rack-steer angle by solving the steady-state bicycle model."""
    a, b = p.cg_to_front_m, p.cg_to_rear_m
    cf, cr = p.cornering_stiffness_front_n_per_rad, p.cornering_stiffness_rear_n_per_rad
    m, v = p.mass_kg, speed
    theta_r = 0.3  # rack steer [rad]
    delta = theta_r / p.steering_ratio
    # unknowns (v_y, r); rows: lateral force balance, yaw moment balance (4.1), (4.2)
    mat = np.array(
        [
            [-(cf + cr) / v, -(cf * a - cr * b) / v - m * v],
            [-(a * cf - b * cr) / v, -(a * a * cf + b * b * cr) / v],
        ]
    )
    rhs = -np.array([cf * delta, a * cf * delta])
    vy, r = np.linalg.solve(mat, rhs)
    fyf = cf * (delta - (vy + a * r) / v)
    torque = fyf * (p.mechanical_trail_m + p.pneumatic_trail_m) / p.steering_ratio
    return torque / theta_r


def test_defaults_and_nominal_road():
    # the model is built from the truth vehicle's defaults (one place for the car)
    p = VehicleParams()
    assert p.mass_kg == 1600.0
    assert (p.cg_to_front_m, p.cg_to_rear_m) == (1.2, 1.6)
    assert p.cornering_stiffness_front_n_per_rad == 120e3
    assert p.cornering_stiffness_rear_n_per_rad == 140e3
    assert (p.mechanical_trail_m, p.pneumatic_trail_m, p.steering_ratio) == (0.02, 0.03, 15.0)
    assert NOMINAL_FRICTION == 0.85
    assert LateralLoadModel.from_vehicle() == LateralLoadModel.from_vehicle(p)


def test_a2_is_understeer_gradient_times_wheelbase():
    p = VehicleParams()
    m = LateralLoadModel.from_vehicle(p)
    assert m.a2_s2 == pytest.approx(p.understeer_gradient_rad_s2_per_m() * p.wheelbase_m)


def test_constants_from_vehicle():
    p = VehicleParams()
    m = LateralLoadModel.from_vehicle(p)
    assert m.a1_m2 == pytest.approx(2.8**2)
    assert m.a2_s2 == pytest.approx(1600 * (1.6 / 120e3 - 1.2 / 140e3))
    assert m.a3_kgm2 == pytest.approx(1600 * 1.6 * 0.05 / 15**2)
    assert m.calibration_factor == 1.0
    np.testing.assert_array_equal(m.as_array(), [m.a1_m2, m.a2_s2, m.a3_kgm2])


@pytest.mark.parametrize("speed", [1.0, 5.0, 35 / 3.6, 20.0, 40.0, 80.0])
def test_formula_matches_direct_bicycle_model(speed):
    p = VehicleParams()
    m = LateralLoadModel.from_vehicle(p)
    assert m.stiffness_nm_per_rad(speed) == pytest.approx(
        direct_bicycle_rack_stiffness(p, speed), rel=1e-10
    )


def test_formula_matches_direct_model_for_another_vehicle():
    p = VehicleParams(
        mass_kg=2100.0,
        cg_to_front_m=1.4,
        cg_to_rear_m=1.5,
        cornering_stiffness_front_n_per_rad=150e3,
        cornering_stiffness_rear_n_per_rad=190e3,
        mechanical_trail_m=0.015,
        pneumatic_trail_m=0.04,
        steering_ratio=13.0,
    )
    m = LateralLoadModel.from_vehicle(p)
    for v in (3.0, 15.0, 33.0):
        assert m.stiffness_nm_per_rad(v) == pytest.approx(
            direct_bicycle_rack_stiffness(p, v), rel=1e-10
        )


def test_limits_and_monotone():
    m = LateralLoadModel.from_vehicle()
    assert m.stiffness_nm_per_rad(0.0) == 0.0
    assert m.stiffness_nm_per_rad(1e5) == pytest.approx(m.high_speed_limit_nm_per_rad, rel=1e-6)
    assert m.high_speed_limit_nm_per_rad == pytest.approx(m.a3_kgm2 / m.a2_s2)
    v = np.linspace(0.0, 200.0, 4001)
    k = m.stiffness_nm_per_rad(v)
    assert np.all(np.diff(k) > 0.0)
    assert np.all(k < m.high_speed_limit_nm_per_rad)
    # small-speed behaviour is quadratic: K ≈ A_3 v² / A_1
    assert m.stiffness_nm_per_rad(0.01) == pytest.approx(m.a3_kgm2 * 1e-4 / m.a1_m2, rel=1e-6)


def test_array_and_scalar_and_compiled_agree():
    m = LateralLoadModel.from_vehicle()
    v = np.array([0.0, 2.0, 10.0, 30.0])
    k = m.stiffness_nm_per_rad(v)
    assert k.shape == v.shape
    for vi, ki in zip(v, k, strict=True):
        assert m.stiffness_nm_per_rad(float(vi)) == pytest.approx(ki, rel=1e-14)
        assert lateral_stiffness(float(vi), *m.as_array()) == pytest.approx(ki, rel=1e-14)


def test_calibrated_scales_a3_only():
    m = LateralLoadModel.from_vehicle()
    c = m.calibrated(1.2)
    assert (c.a1_m2, c.a2_s2) == (m.a1_m2, m.a2_s2)
    assert c.a3_kgm2 == pytest.approx(1.2 * m.a3_kgm2)
    assert c.calibration_factor == pytest.approx(1.2)
    assert c.stiffness_nm_per_rad(12.0) == pytest.approx(1.2 * m.stiffness_nm_per_rad(12.0))
    cc = c.calibrated(0.5)
    assert cc.calibration_factor == pytest.approx(0.6)
    assert m.a3_kgm2 == LateralLoadModel.from_vehicle().a3_kgm2  # original untouched


@pytest.mark.parametrize("factor", [0.0, -1.0, float("nan"), 1e3])
def test_calibrated_rejects_bad_factor(factor):
    with pytest.raises(ParameterError) as info:
        LateralLoadModel.from_vehicle().calibrated(factor)
    assert info.value.field == "factor"


# Field validation of VehicleParams itself is covered by test_vehicle.py.


def test_oversteering_vehicle_is_rejected():
    p = VehicleParams(cg_to_front_m=1.6, cg_to_rear_m=1.2, cornering_stiffness_rear_n_per_rad=90e3)
    with pytest.raises(ParameterError, match="understeer") as info:
        LateralLoadModel.from_vehicle(p)
    assert info.value.field == "cornering_stiffness_rear_n_per_rad"
    # neutral steer (b/C_f == a/C_r) is rejected too: pole at infinite speed
    neutral = VehicleParams(
        cg_to_front_m=1.4,
        cg_to_rear_m=1.4,
        cornering_stiffness_front_n_per_rad=130e3,
        cornering_stiffness_rear_n_per_rad=130e3,
    )
    with pytest.raises(ParameterError, match="understeer"):
        LateralLoadModel.from_vehicle(neutral)
    with pytest.raises(ParameterError) as info:
        LateralLoadModel.from_vehicle(VehicleParams(mechanical_trail_m=0.0, pneumatic_trail_m=0.0))
    assert info.value.field == "pneumatic_trail_m"


@pytest.mark.parametrize("speed", [-1.0, float("nan"), float("inf")])
def test_bad_speed_names_field(speed):
    m = LateralLoadModel.from_vehicle()
    with pytest.raises(ParameterError) as info:
        m.stiffness_nm_per_rad(speed)
    assert info.value.field == "speed_mps"
    with pytest.raises(ParameterError) as info:
        m.stiffness_nm_per_rad(np.array([1.0, speed]))
    assert info.value.field == "speed_mps"


def test_model_constants_validated():
    with pytest.raises(ParameterError) as info:
        LateralLoadModel(a1_m2=1.0, a2_s2=-1.0, a3_kgm2=1.0)
    assert info.value.field == "a2_s2"


def test_tyre_damping_table_interpolates_and_holds_beyond_its_ends():
    m = LateralLoadModel(
        a1_m2=7.84, a2_s2=0.01, a3_kgm2=0.5,
        tyre_damping_speeds_mps=(5.0, 10.0, 20.0), tyre_damping_nms_per_rad=(1.0, 0.0, -2.0),
    )  # fmt: skip
    assert m.tyre_damping(0.0) == 1.0 and m.tyre_damping(5.0) == 1.0
    assert m.tyre_damping(7.5) == pytest.approx(0.5)
    assert m.tyre_damping(15.0) == pytest.approx(-1.0)
    assert m.tyre_damping(50.0) == -2.0
    assert LateralLoadModel.from_vehicle().tyre_damping(20.0) == 0.0
    assert m.calibrated(1.1).tyre_damping_table()[1].tolist() == [1.0, 0.0, -2.0]


@pytest.mark.parametrize(
    ("field", "speeds", "values"),
    [
        ("tyre_damping_nms_per_rad", (1.0, 2.0), (0.1,)),
        ("tyre_damping_speeds_mps", (2.0, 1.0), (0.1, 0.2)),
        ("tyre_damping_speeds_mps", (-1.0, 1.0), (0.1, 0.2)),
        ("tyre_damping_speeds_mps", tuple(float(i) for i in range(17)), (0.0,) * 17),
        ("tyre_damping_nms_per_rad", (1.0, 2.0), (0.1, float("nan"))),
    ],
)
def test_bad_tyre_damping_tables_are_refused(field, speeds, values):
    with pytest.raises(ParameterError, match=field):
        LateralLoadModel(
            a1_m2=7.84, a2_s2=0.01, a3_kgm2=0.5,
            tyre_damping_speeds_mps=speeds, tyre_damping_nms_per_rad=values,
        )  # fmt: skip


def test_load_dynamics_are_the_steer_in_steady_state_and_lag_at_a_weave():
    from sbw_eval.stack.lateral_load import dynamic_steer_series

    model = LateralLoadModel.from_vehicle()
    d = model.dynamics_array()
    t = np.arange(8000) * 1e-3
    steady = dynamic_steer_series(np.full(t.size, 0.3), np.full(t.size, 20.0), d, 1e-3)
    assert steady[-1] == pytest.approx(0.3, rel=1e-6)
    weave = 0.3 * np.sin(2 * np.pi * 1.0 * t)
    out = dynamic_steer_series(weave, np.full(t.size, 20.0), d, 1e-3)
    late = t >= 3.0
    z = np.exp(-2j * np.pi * t[late])
    phase = np.angle(np.sum(out[late] * z) / np.sum(weave[late] * z), deg=True)
    assert -60.0 < phase < -1.0  # the load lags the steer
    # without dynamics the column is the steer itself
    none = LateralLoadModel(a1_m2=7.84, a2_s2=0.01, a3_kgm2=0.5).dynamics_array()
    np.testing.assert_array_equal(
        dynamic_steer_series(weave, np.full(t.size, 20.0), none, 1e-3), weave
    )
    # at standstill the dynamics hold their steady state: no division by the speed
    still = dynamic_steer_series(weave, np.zeros(t.size), d, 1e-3)
    np.testing.assert_array_equal(still, weave)
