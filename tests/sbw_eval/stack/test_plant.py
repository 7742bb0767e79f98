import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.plant import HandWheelParams, plant_substep

J, B, F = 0.0019, 0.011, 0.25


def integrate(theta, omega, torque, n, h=5e-5, damping=B, friction=F):
    out = []
    for _ in range(n):
        theta, omega = plant_substep(theta, omega, torque, J, damping, friction, h)
        out.append((theta, omega))
    return np.array(out)


@pytest.mark.parametrize("torque", [0.0, 0.1, -0.2, 0.25, -0.25])
def test_wheel_at_rest_with_torque_below_friction_stays_exactly_at_rest(torque):
    traj = integrate(0.3, 0.0, torque, 20000)
    assert np.all(traj[:, 0] == 0.3)
    assert np.all(traj[:, 1] == 0.0)


def test_wheel_breaks_away_above_friction_with_the_analytic_acceleration():
    h = 1e-6
    theta, omega = plant_substep(0.0, 0.0, 0.35, J, 0.0, F, h)
    assert omega == pytest.approx(h * (0.35 - F) / J, rel=1e-12)
    assert theta == pytest.approx(0.5 * h * omega)


def test_coasting_wheel_stops_under_friction_and_does_not_chatter():
    # moving at 2 rad/s with no applied torque: friction decelerates it to rest,
    # after which velocity stays exactly zero (no sign flips)
    traj = integrate(0.0, 2.0, 0.0, 40000)
    omega = traj[:, 1]
    stop = int(np.argmax(omega == 0.0))
    assert stop > 0
    assert np.all(omega[stop:] == 0.0)
    assert np.all(omega[:stop] > 0.0)
    # pure Coulomb + viscous stopping time: t = J/B ln(1 + B w0 / F)
    t_stop = J / B * np.log(1 + B * 2.0 / F)
    assert stop * 5e-5 == pytest.approx(t_stop, rel=1e-2)


def test_viscous_decay_matches_exponential_without_friction():
    h = 1e-5
    traj = integrate(0.0, 1.0, 0.0, 1000, h=h, friction=0.0)
    t = np.arange(1, 1001) * h
    np.testing.assert_allclose(traj[:, 1], np.exp(-B / J * t), rtol=2e-3)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"inertia_kgm2": -0.001},
        {"inertia_kgm2": 0.0},
        {"inertia_kgm2": float("nan")},
        {"damping_nms_per_rad": -1.0},
        {"friction_nm": float("inf")},
        {"substeps": 0},
        {"substeps": 2.5},
    ],
)
def test_bad_plant_parameters_name_the_field(kwargs):
    with pytest.raises(ParameterError) as err:
        HandWheelParams(**kwargs)
    assert next(iter(kwargs)) in str(err.value)
