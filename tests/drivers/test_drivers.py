import numpy as np
import pytest

from drivers.arm import Arm, ArmParams
from drivers.base import Driver, to_action
from drivers.preview import PreviewDriver
from drivers.scripted import (
    HandsOffDriver,
    LaneChangeDriver,
    TorqueStepDriver,
    TransitionDriver,
    WeaveDriver,
)
from envs.observation import N_OBS, OBS_CURV_0, OBS_CURV_1, OBS_SPEED
from sbw_eval.errors import ParameterError
from sbw_eval.stack.vehicle import VehicleParams

ALL = [WeaveDriver(), TransitionDriver(), LaneChangeDriver(), HandsOffDriver(), TorqueStepDriver(),
       PreviewDriver()]  # fmt: skip


@pytest.mark.parametrize("driver", ALL, ids=lambda d: type(d).__name__)
def test_every_driver_honours_the_interface(driver):
    assert isinstance(driver, Driver)
    obs = np.zeros(N_OBS, dtype=np.float32)
    obs[OBS_SPEED] = 20.0
    driver.reset(seed=0)
    first = [driver.act(obs, {}) for _ in range(200)]
    driver.reset(seed=0)
    again = [driver.act(obs, {}) for _ in range(200)]
    assert first == again and all(np.isfinite(first))


def test_weave_target_is_a_sine():
    d = WeaveDriver(amplitude_rad=0.4, frequency_hz=0.5)
    assert d.target_rad(0.5) == pytest.approx(0.4)
    assert d.target_rad(1.0) == pytest.approx(0.0, abs=1e-12)


def test_hands_off_driver_holds_then_applies_no_torque():
    arm = ArmParams(stiffness_nm_per_rad=6.0, damping_nms_per_rad=0.0, reflex_delay_s=0.1)
    d = HandsOffDriver(hold_rad=0.2, release_s=0.3, arm=arm)  # 15 decisions held
    obs = np.zeros(N_OBS, dtype=np.float32)
    before = [d.act(obs, {}) for _ in range(15)]
    after = [d.act(obs, {}) for _ in range(20)]
    assert before[:5] == [0.0] * 5  # the reflex delay: 0.1 s = 5 decisions
    assert before[5:] == pytest.approx([6.0 * 0.2] * 10)
    assert after == [0.0] * 20


def test_transition_ramps_at_its_rate_and_holds():
    d = TransitionDriver(rate_rad_s=0.1, final_rad=0.5)
    assert d.target_rad(2.0) == pytest.approx(0.2)
    assert d.target_rad(10.0) == pytest.approx(0.5)


def test_arm_delays_the_target_and_holds_against_the_feel():
    arm = Arm(
        ArmParams(stiffness_nm_per_rad=5.0, damping_nms_per_rad=0.0, reflex_delay_s=0.04), 0.02
    )
    assert arm.torque_nm(1.0, 0.0, 0.0, 0.3) == pytest.approx(0.3)  # target not seen yet
    assert arm.torque_nm(1.0, 0.0, 0.0, 0.3) == pytest.approx(0.3)
    assert arm.torque_nm(1.0, 0.0, 0.0, 0.3) == pytest.approx(0.3 + 5.0)  # after 2 decisions


def test_preview_feedforward_is_the_steady_state_steer():
    p = VehicleParams()
    d = PreviewDriver(far_weight=0.0)
    obs = np.zeros(N_OBS, dtype=np.float32)
    obs[OBS_SPEED] = 20.0
    obs[OBS_CURV_0] = 0.01
    obs[OBS_CURV_1] = 0.05  # ignored with far_weight 0
    expected = (
        p.steering_ratio * (p.wheelbase_m + p.understeer_gradient_rad_s2_per_m() * 400.0) * 0.01
    )
    assert d.desired_angle_rad(obs) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize(
    "factory, field",
    [
        (lambda: WeaveDriver(frequency_hz=0.0), "frequency_hz"),
        (lambda: TransitionDriver(rate_rad_s=-1.0), "rate_rad_s"),
        (lambda: HandsOffDriver(hold_rad=np.nan), "hold_rad"),
        (lambda: ArmParams(stiffness_nm_per_rad=0.0), "stiffness_nm_per_rad"),
        (lambda: PreviewDriver(near_s=0.0), "near_s"),
        (lambda: to_action(np.inf, 8.0), "torque_nm"),
    ],
)
def test_bad_driver_parameters(factory, field):
    with pytest.raises(ParameterError, match=field):
        factory()


def test_driver_parameters_kept_per_class_are_the_signatures() -> None:
    """The parameters read once per class are those of each call's signature."""
    import inspect

    from drivers.catalogue import DRIVERS, driver_parameters

    for name, cls in DRIVERS.items():
        want = tuple(
            p
            for p in inspect.signature(cls).parameters
            if p not in ("decision_dt_s", "arm", "vehicle")
        )
        assert driver_parameters(name) == want
        assert driver_parameters(name) == want  # the kept tuple
