import json

import numpy as np
import pytest

from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.stack.handwheel import HandWheelScenario, simulate_handwheel
from sbw_eval.stack.steering_model import (
    DEFAULT_TABLE_PATH,
    N_DAMP,
    N_STIFF,
    ArtificialSteeringModel,
    basis,
    equilibrium_rate,
    equilibrium_scale,
    interp_coefficients,
    load_table,
)


def test_f20_is_identity_and_all_basis_functions_are_odd_and_zero_at_origin():
    for x in np.linspace(-90, 90, 37):
        assert basis(20, x) == pytest.approx(x, abs=1e-12)
    for i in range(1, 31):
        assert basis(i, 0.0) == 0.0
        assert basis(i, -7.3) == pytest.approx(-basis(i, 7.3))


def test_basis_concave_below_20_convex_above_with_slope_i_plus_20_over_40():
    x = np.linspace(0.0, 60.0, 601)
    for i in (1, 10, 19, 21, 30):
        y = np.array([basis(i, v) for v in x])
        second = np.diff(y, 2)
        assert np.all(second < 0) if i < 20 else np.all(second > 0)
        slope = (basis(i, 1e-7) - basis(i, -1e-7)) / 2e-7
        assert slope == pytest.approx((i + 20) / 40, rel=1e-5)


def test_speed_interpolation_is_linear_between_grid_points():
    grid = np.array([0.0, 10.0, 20.0])
    tab = np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 7.0]])
    out = np.empty(2)
    interp_coefficients(15.0, grid, tab, out)
    np.testing.assert_allclose(out, [3.0, 5.0])
    interp_coefficients(10.0, grid, tab, out)
    np.testing.assert_allclose(out, [2.0, 3.0])
    interp_coefficients(99.0, grid, tab, out)
    np.testing.assert_allclose(out, [4.0, 7.0])
    interp_coefficients(2.5, grid, tab, out)
    np.testing.assert_allclose(out, [0.5, 1.5])


def test_zero_speed_set_prepended_per_3_8_and_3_9():
    table = load_table()
    grid, a, b = table.grid()
    z = table.zero_speed
    assert grid[0] == 0.0
    assert a[0, N_STIFF - 1] == z.k_tire_nm_per_deg
    assert np.count_nonzero(a[0]) <= 1
    assert b[0, 19] == z.b0_nm_per_dps and b[0, N_DAMP - 1] == z.f0_nm
    assert np.count_nonzero(b[0]) <= 2
    model = ArtificialSteeringModel(table)
    # at zero speed the model is b0*rate + F0 sat(F_sen rate) + k_tire (theta - theta0)
    th, rate = np.deg2rad(12.0), np.deg2rad(3.0)
    expected = (
        z.b0_nm_per_dps * 3.0
        + z.f0_nm * min(1.0, table.f_sen_per_dps * 3.0)
        + z.k_tire_nm_per_deg * (12.0 - 4.0)
    )
    assert model.torque_nm(th, rate, 0.0, theta0_rad=np.deg2rad(4.0)) == pytest.approx(expected)


def test_equilibrium_frozen_inside_elastic_limit_and_dragged_beyond():
    lim = np.deg2rad(35.0)
    assert equilibrium_rate(np.deg2rad(30.0), 0.0, lim, 2.0) == 0.0
    r = equilibrium_rate(np.deg2rad(50.0), 0.0, lim, 2.0)
    assert r == pytest.approx(2.0 * np.deg2rad(15.0))
    assert equilibrium_rate(np.deg2rad(-50.0), 0.0, lim, 2.0) == pytest.approx(-r)
    assert equilibrium_scale(0.0) == 1.0
    assert equilibrium_scale(5.0) == pytest.approx(0.5)
    assert equilibrium_scale(12.0) == 0.0


@pytest.mark.slow
def test_released_wheel_at_standstill_stops_short_of_centre_after_a_large_turn():
    # hold the wheel at 80 deg (beyond the 35 deg elastic limit) at zero speed, then
    # let go: the elastic equilibrium has moved, so the wheel stops well off centre
    n_hold, n_free = 3000, 3000
    z = load_table().zero_speed
    hold_nm = z.k_tire_nm_per_deg * 80.0 + 0.3
    torque = np.concatenate((np.full(n_hold, hold_nm), np.zeros(n_free)))
    runs = simulate_handwheel(
        [
            HandWheelScenario(
                mode="continuous",
                theta_init_rad=np.deg2rad(80.0),
                driver_torque_nm=torque,
                speed_kph=0.0,
                duration_s=6.0,
            )
        ]
    )
    sig = runs[0].signals
    final_deg = np.rad2deg(sig["theta_rad"][-1])
    theta0_deg = np.rad2deg(sig["theta0_rad"][-1])
    assert theta0_deg > 10.0
    assert final_deg > 10.0
    # at 30 km/h the same release returns (nearly) to centre: the equilibrium fades (3.10)
    runs = simulate_handwheel(
        [
            HandWheelScenario(
                mode="continuous",
                theta_init_rad=np.deg2rad(80.0),
                driver_torque_nm=0.0,
                speed_kph=30.0,
                duration_s=3.0,
            )
        ]
    )
    assert abs(np.rad2deg(runs[0].signals["theta_rad"][-1])) < 10.0


def test_linearisation_matches_numerical_derivatives_of_the_model():
    model = ArtificialSteeringModel()
    for v in (10.0, 55.0, 80.0):
        lin = model.linearize(v)
        eps = 1e-7
        k_num = (model.torque_nm(eps, 0.0, v) - model.torque_nm(-eps, 0.0, v)) / (2 * eps)
        assert lin.k_m == pytest.approx(k_num, rel=1e-5)
        _a, b = model.table.coefficients(v)
        # damping slope excluding the friction term, which saturates
        from sbw_eval.stack.steering_model import damping_torque

        b_num = (damping_torque(eps, b) - damping_torque(-eps, b)) / (2 * eps)
        assert lin.b_m == pytest.approx(b_num, rel=1e-5)
        assert lin.f_m == b[-1]


def test_shipped_table_loads_with_nonnegative_coefficients():
    table = load_table()
    assert table.a.shape[1] == N_STIFF and table.b.shape[1] == N_DAMP
    assert np.all(table.a >= 0) and np.all(table.b >= 0)
    assert table.speeds_kph[0] == 10.0 and table.speeds_kph[-1] == 140.0


@pytest.mark.parametrize(
    "mutate, key",
    [
        (lambda d: d.update(extra=1), "extra"),
        (lambda d: d.pop("a"), "a"),
        (lambda d: d.update(f_sen_per_dps=-1.0), "f_sen_per_dps"),
        (lambda d: d["zero_speed"].update(theta_limit_deg=0.0), "theta_limit_deg"),
        (lambda d: d["zero_speed"].update(k_tyre=1.0), "zero_speed"),
        (lambda d: d["b"][0].__setitem__(3, -0.1), "b"),
    ],
)
def test_bad_table_files_are_rejected_naming_the_key(tmp_path, mutate, key):
    data = json.loads(DEFAULT_TABLE_PATH.read_text())
    mutate(data)
    p = tmp_path / "t.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ConfigFileError, match=key):
        load_table(p)


def test_negative_speed_is_rejected():
    with pytest.raises(ParameterError, match="speed_kph"):
        load_table().coefficients(-1.0)
