"""Actuators of chapter 2, the chapter-1 baselines, the return and flip tests."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.actuators import GearedMotorParams, MrDamperParams, mr_damper_torque
from sbw_eval.stack.kernel import torque_sensor_step
from sbw_eval.stack.simulate import SbwConfig, simulate
from sbw_eval.studies.compare_feel import _inputs, _scored
from sbw_eval.studies.flip_test import run_flip_test
from sbw_eval.studies.return_test import run_vehicle_return_test
from sbw_eval.studies.road_estimate import study_config

RELEASES = (60.0, 40.0, 20.0)


def test_unknown_actuator_is_rejected():
    with pytest.raises(ParameterError, match="actuator"):
        SbwConfig(actuator="hydraulic")


def test_a_gear_without_ripple_or_backlash_is_the_direct_drive_bit_for_bit():
    inp = _inputs(40.0, 8.0, 0.0)
    direct = simulate(study_config(), inp)
    ideal = GearedMotorParams(ripple_amplitude_nm=0.0, backlash_rad=0.0)
    geared = simulate(replace(study_config(), actuator="geared", geared=ideal), inp)
    pd.testing.assert_frame_equal(direct, geared)


def test_gear_amplified_ripple_widens_the_torque_hysteresis_on_the_same_weave():
    inp = _inputs(40.0, 12.0, 0.0)
    direct = _scored(study_config(), inp)
    geared = _scored(replace(study_config(), actuator="geared"), inp)
    assert geared["hysteresis_area_nm_deg"] > 1.05 * direct["hysteresis_area_nm_deg"]
    assert geared["hf_torque_rms_nm"] > 3.0 * direct["hf_torque_rms_nm"]  # the ripple itself


def test_the_mr_damper_cannot_push_a_wheel_at_rest():
    p = MrDamperParams().as_array()
    x = np.zeros(4)
    assert mr_damper_torque(p, x, 2.0, 0.0, 1e-3) == 0.0  # at rest: no current, z = 0
    x[2] = 0.0
    moving = mr_damper_torque(p, x, 2.0, 1.0, 1e-3)  # command against the motion: dissipates
    assert moving > 0.0
    x[:] = 0.0
    helping = mr_damper_torque(p, x, -2.0, 1.0, 1e-3)  # command along the motion: no current
    assert helping == pytest.approx(MrDamperParams().viscous_nms_per_rad * 1.0)


@pytest.mark.slow
def test_the_mr_damper_does_not_return_the_wheel_to_centre():
    r = run_vehicle_return_test("proposed", 80.0, release_angles_deg=RELEASES, actuator="mr-damper")
    assert not r.converged
    assert (r.releases["remaining_angle_deg"] > 0.9 * r.releases["release_deg"]).all()


@pytest.mark.slow
def test_return_test_converges_for_admittance_and_proposed_not_for_torque_feedback():
    res = {
        c: run_vehicle_return_test(c, 80.0)
        for c in ("proposed", "admittance", "torque-feedback-smc")
    }
    assert res["proposed"].converged
    assert res["admittance"].converged
    assert not res["torque-feedback-smc"].converged
    d = res["admittance"].to_dict()
    for key in ("speed_kph", "gamma", "target", "rendered", "overshoot_ratio", "converged"):
        assert key in d


@pytest.mark.slow
def test_flip_test_keys_and_admittance_settles():
    r = run_flip_test("admittance", 70.0)
    assert {"overshoot_deg", "settling_time_s", "peak_torque_nm", "converged"} <= set(r)
    assert r["converged"] and r["settling_time_s"] > 0.0
    assert r["angle_at_release_deg"] > 10.0


def test_torque_sensor_quantizes_and_holds():
    assert torque_sensor_step(0, 1, 0.01, 100.0, 0.123456, 0.0) == pytest.approx(0.12)
    assert torque_sensor_step(3, 4, 0.01, 100.0, 0.5, 0.12) == 0.12  # held between updates
    assert torque_sensor_step(4, 4, 0.01, 100.0, 0.5, 0.12) == pytest.approx(0.5)


def test_compare_feel_runs_every_controller_on_the_chosen_actuator():
    from sbw_eval.studies.compare_feel import run_compare_feel

    names = ("proposed", "admittance")
    direct = run_compare_feel("smooth", duration_s=12.0, controllers=names, actuator="direct")
    geared = run_compare_feel("smooth", duration_s=12.0, controllers=names, actuator="geared")
    for name in names:  # the gear's ripple reaches the hands of every controller, plug-ins too
        assert geared[name]["hf_torque_rms_nm"] > 1.5 * direct[name]["hf_torque_rms_nm"], name
