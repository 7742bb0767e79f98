import numpy as np
import pytest
from scipy.integrate import trapezoid

from sbw_eval.errors import ParameterError
from sbw_eval.stack.energy import (
    energy_bookkeeping,
    largest_rise,
    potential_energy,
    shifted_rises,
)


@pytest.mark.parametrize("theta", [0.0, 0.00123, 0.0174, -0.0091, 0.3])
def test_potential_energy_is_the_integral_of_the_quantized_spring(theta):
    k, delta = 1.4, np.deg2rad(0.1)

    def spring(x):
        return k * delta * (np.floor(x / delta) + 0.5)  # (5.8)

    x = np.linspace(0.0, theta, 2_000_001)
    num = trapezoid(spring(x), x)
    assert potential_energy(np.array(theta), k, delta) == pytest.approx(num, abs=1e-9)
    assert potential_energy(np.array(theta), k, delta) >= 0


def test_largest_rise():
    assert largest_rise(np.array([3.0, 2.0, 2.5, 1.0, 1.2])) == pytest.approx(0.5)
    assert largest_rise(np.array([3.0, 2.0, 1.0])) == 0.0


def test_bookkeeping_of_a_decaying_oscillation_generates_nothing():
    t = np.linspace(0, 2, 2001)
    w = 30.0
    theta = 0.5 * np.exp(-t) * np.cos(w * t)
    omega = -0.5 * np.exp(-t) * (np.cos(w * t) + w * np.sin(w * t))
    # J th'' + 2J th' + J(w^2+1) th = 0: the stored energy can only fall
    rep = energy_bookkeeping(
        theta, omega, k_m=(w**2 + 1) * 0.0019, inertia_kgm2=0.0019, resolution_rad=1e-9
    )
    assert rep.dissipated_j[-1] > 0
    assert not rep.energy_generated


def test_bookkeeping_rejects_nan():
    with pytest.raises(ParameterError, match="theta_rad"):
        energy_bookkeeping(
            np.array([0.0, np.nan]), np.zeros(2), k_m=1.0, inertia_kgm2=1.0, resolution_rad=0.01
        )


def test_driver_work_is_not_generated_energy():
    """A free inertia pushed by a constant torque: H rises by exactly the work put in."""
    j, torque, t_s = 0.002, 0.3, 1e-3
    n = 400
    t = np.arange(n) * t_s
    omega = torque / j * t
    theta = 0.5 * torque / j * t**2
    hands_off = energy_bookkeeping(theta, omega, k_m=0.0, inertia_kgm2=j, resolution_rad=1e-3)
    driven = energy_bookkeeping(
        theta, omega, k_m=0.0, inertia_kgm2=j, resolution_rad=1e-3,
        driver_torque_nm=np.full(n, torque),
    )  # fmt: skip
    assert hands_off.energy_generated  # without the work the rise looks generated
    assert driven.generated_j == pytest.approx(0.0, abs=1e-9 * hands_off.generated_j + 1e-12)
    assert not driven.energy_generated
    with pytest.raises(ParameterError, match="driver_torque_nm"):
        energy_bookkeeping(
            theta, omega, k_m=0.0, inertia_kgm2=j, resolution_rad=1e-3,
            driver_torque_nm=np.ones(3),
        )  # fmt: skip


def test_shifted_rises_equal_largest_rise_bit_for_bit():
    rng = np.random.default_rng(3)
    base = np.cumsum(rng.normal(size=5000))
    q = 0.5 * np.cumsum(rng.normal(size=5000)) ** 2
    ks = np.concatenate(([0.0], np.linspace(0.0, 3.0, 17), [1e-9, 250.0]))
    got = shifted_rises(base, q, ks)
    want = [largest_rise(base + k * q) for k in ks]
    assert got.tolist() == want  # exact: the same products, sums and running extrema


def test_shifted_rises_of_a_falling_sequence_are_zero():
    t = np.linspace(0.0, 1.0, 50)
    assert shifted_rises(-t, t * t, np.array([0.0, 0.5])).tolist() == [0.0, 0.0]


def test_shifted_rises_bad_shapes_are_named():
    with pytest.raises(ParameterError, match="q"):
        shifted_rises(np.zeros(4), np.zeros(3), np.zeros(1))
    with pytest.raises(ParameterError, match="q"):
        shifted_rises(np.zeros(0), np.zeros(0), np.zeros(1))
