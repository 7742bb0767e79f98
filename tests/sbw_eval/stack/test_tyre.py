import math

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.tyre import (
    brush_pneumatic_trail,
    brush_tyre_curve,
    brush_tyre_forces,
    linear_tyre_forces,
    sliding_slip_angle,
    tyre_forces,
)

FZ = 8969.0  # front axle static load of the default car [N]
C = 120_000.0  # front axle cornering stiffness [N/rad]
T0 = 0.03  # pneumatic trail at zero slip [m]
DEG = math.pi / 180.0


@pytest.mark.parametrize("mu", [0.1, 0.5, 0.85, 1.2])
@pytest.mark.parametrize("alpha", [1e-5, -3e-5, 1e-4, -1e-4])
def test_linear_range_force_and_moment(mu, alpha):
    fy, mz = tyre_forces(alpha, FZ, mu, C, T0)
    x = C * abs(math.tan(alpha)) / (3 * mu * FZ)
    # Fy = -C tan(a) (1 - x + x^2/3): relative deviation from linear is about x
    assert fy == pytest.approx(-C * alpha, rel=1.5 * x + 1e-9)
    assert mz == pytest.approx(T0 * C * alpha, rel=4 * x + 1e-9)


@pytest.mark.parametrize("mu", [0.1, 0.3, 0.5, 0.85, 1.2])
def test_force_never_exceeds_friction_limit_and_reaches_it_at_full_sliding(mu):
    alphas = np.linspace(-math.pi, math.pi, 20001)
    a_sl = sliding_slip_angle(FZ, mu, C)
    assert a_sl == pytest.approx(math.atan(3 * mu * FZ / C))
    fy, mz = np.array([tyre_forces(float(a), FZ, mu, C, T0) for a in alphas]).T
    assert np.all(np.abs(fy) <= mu * FZ * (1 + 1e-12))
    sliding = np.abs(alphas) >= a_sl
    assert sliding.any()
    # pytest.approx(mu·FZ, rel=1e-12) at every sliding angle, as one array comparison
    assert np.all(np.abs(np.abs(fy[sliding]) - mu * FZ) <= 1e-12 * mu * FZ)
    assert np.all(mz[sliding] == 0.0)
    # continuous at the sliding limit
    fy_below, mz_below = tyre_forces(a_sl * (1 - 1e-7), FZ, mu, C, T0)
    assert abs(fy_below) == pytest.approx(mu * FZ, rel=1e-6)
    assert abs(mz_below) < 1e-6 * mu * FZ * T0


def test_force_is_odd_and_saturates_monotonically():
    alphas = np.linspace(0.0, 0.5, 2001)
    fy = np.array([tyre_forces(float(a), FZ, 0.85, C, T0)[0] for a in alphas])
    fy_neg = np.array([tyre_forces(float(-a), FZ, 0.85, C, T0)[0] for a in alphas])
    np.testing.assert_allclose(fy_neg, -fy, rtol=0, atol=1e-9)
    assert np.all(np.diff(-fy) >= -1e-9)


def test_pneumatic_trail_collapses_to_zero_at_full_sliding():
    mu = 0.85
    a_sl = sliding_slip_angle(FZ, mu, C)
    assert brush_pneumatic_trail(0.0, FZ, mu, C, T0) == pytest.approx(T0)
    alphas = np.linspace(1e-6, a_sl, 500)
    tp = np.array([brush_pneumatic_trail(float(a), FZ, mu, C, T0) for a in alphas])
    assert np.all(np.diff(tp) < 0)
    assert tp[-1] == pytest.approx(0.0, abs=1e-15)
    assert brush_pneumatic_trail(1.5 * a_sl, FZ, mu, C, T0) == 0.0
    # Mz = -t_p Fy along the curve
    for a, t in zip(alphas[:-1], tp[:-1], strict=True):
        fy, mz = tyre_forces(float(a), FZ, mu, C, T0)
        assert mz == pytest.approx(-t * fy, rel=1e-9)


def test_aligning_moment_peaks_before_the_force_saturates():
    # brush model: Mz ∝ x (1 - x)^3 peaks at x = 1/4, long before Fy saturates (x = 1)
    mu = 0.85
    a_sl = sliding_slip_angle(FZ, mu, C)
    alphas = np.linspace(0.0, a_sl, 4001)
    mz = np.array([tyre_forces(float(a), FZ, mu, C, T0)[1] for a in alphas])
    a_peak = alphas[int(np.argmax(mz))]
    assert math.tan(a_peak) == pytest.approx(0.25 * math.tan(a_sl), rel=2e-3)


def test_wheel_goes_light_on_ice_where_dry_is_still_linear():
    alpha = 0.5 * DEG
    fy_dry, mz_dry = tyre_forces(alpha, FZ, 0.85, C, T0)
    fy_ice, mz_ice = tyre_forces(alpha, FZ, 0.1, C, T0)
    # dry: force within 5 % of linear
    assert fy_dry == pytest.approx(-C * alpha, rel=0.05)
    # ice: force already down by a third, aligning moment by three quarters
    assert abs(fy_ice) < 0.7 * abs(fy_dry)
    assert mz_ice < 0.3 * mz_dry
    # trail, hence torque per unit force, also collapses
    assert brush_pneumatic_trail(alpha, FZ, 0.1, C, T0) < 0.4 * T0
    assert brush_pneumatic_trail(alpha, FZ, 0.85, C, T0) > 0.9 * T0
    # beyond the ice sliding angle (1.3 deg) the ice moment is gone, dry is near-linear
    alpha = 1.5 * DEG
    assert tyre_forces(alpha, FZ, 0.1, C, T0)[1] == 0.0
    assert tyre_forces(alpha, FZ, 0.85, C, T0)[0] == pytest.approx(-C * alpha, rel=0.15)


@pytest.mark.parametrize(("fz", "mu"), [(0.0, 0.85), (-100.0, 0.85), (FZ, 0.0), (FZ, -0.2)])
def test_lifted_wheel_or_no_grip_gives_zero(fz, mu):
    assert brush_tyre_forces(0.1, fz, mu, C, T0) == (0.0, 0.0)
    assert brush_pneumatic_trail(0.1, fz, mu, C, T0) == 0.0


def test_angles_beyond_pi_are_wrapped():
    a = 0.01
    np.testing.assert_allclose(
        tyre_forces(a + 2 * math.pi, FZ, 0.85, C, T0), tyre_forces(a, FZ, 0.85, C, T0), rtol=1e-9
    )


def test_linear_tyre_has_the_same_signature_and_no_limit():
    fy, mz = linear_tyre_forces(0.3, FZ, 0.1, C, T0)
    assert fy == pytest.approx(-C * 0.3)
    assert mz == pytest.approx(T0 * C * 0.3)


def test_vectorised_curve_matches_scalar_function():
    alphas = np.linspace(-0.3, 0.3, 60).reshape(3, 20)
    fy, mz = brush_tyre_curve(alphas, fz_n=FZ, mu=0.5, c_alpha_n_per_rad=C, trail_m=T0)
    assert fy.shape == alphas.shape
    ref = tyre_forces(float(alphas[1, 7]), FZ, 0.5, C, T0)
    assert (fy[1, 7], mz[1, 7]) == pytest.approx(ref)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mu": 0.0}, "mu"),
        ({"mu": -0.5}, "mu"),
        ({"mu": float("nan")}, "mu"),
        ({"fz_n": -1.0}, "fz_n"),
        ({"fz_n": float("inf")}, "fz_n"),
        ({"c_alpha_n_per_rad": 0.0}, "c_alpha_n_per_rad"),
        ({"trail_m": -0.01}, "trail_m"),
        ({"alpha_rad": [0.0, float("nan")]}, "alpha_rad"),
    ],
)
def test_bad_tyre_inputs_raise_naming_the_field(kwargs, field):
    args = {"alpha_rad": [0.01], "fz_n": FZ, "mu": 0.85, "c_alpha_n_per_rad": C, "trail_m": T0}
    args.update(kwargs)
    alpha = args.pop("alpha_rad")
    with pytest.raises(ParameterError) as info:
        brush_tyre_curve(alpha, **args)
    assert info.value.field == field
    assert field in str(info.value)
