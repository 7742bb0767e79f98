import numpy as np
import pytest

from sbw_eval.stack.lateral_load import LateralLoadModel
from sbw_eval.stack.simulate import DRY_CALIBRATED, SbwConfig, default_load_model
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.studies.calibration import calibrate, calibrate_tyre_damping
from sbw_eval.studies.road_estimate import run_estimate


@pytest.mark.slow
def test_shipped_calibration_is_what_calibrate_produces():
    fitted = calibrate()
    assert fitted.a1_m2 == pytest.approx(DRY_CALIBRATED.a1_m2)
    assert fitted.a2_s2 == pytest.approx(DRY_CALIBRATED.a2_s2, rel=0.01)
    assert fitted.a3_kgm2 == pytest.approx(DRY_CALIBRATED.a3_kgm2, rel=0.01)


@pytest.mark.slow
def test_shipped_tyre_damping_is_what_calibrate_tyre_damping_produces():
    fitted = calibrate_tyre_damping(DRY_CALIBRATED)
    np.testing.assert_allclose(
        fitted.tyre_damping_speeds_mps, DRY_CALIBRATED.tyre_damping_speeds_mps, rtol=1e-12
    )
    np.testing.assert_allclose(
        fitted.tyre_damping_nms_per_rad,
        DRY_CALIBRATED.tyre_damping_nms_per_rad,
        rtol=0.01,
        atol=5e-3,
    )
    # the load dynamics carry the tyre's lag: what is left of its rate term is small
    # (it was +1.0 N·m·s/rad at 35 km/h and −5.1 at 130 km/h with the steady-state model)
    assert max(abs(b) for b in DRY_CALIBRATED.tyre_damping_nms_per_rad) < 0.3


def test_shipped_model_carries_the_vehicle_dynamics():
    assert DRY_CALIBRATED.dynamics == VehicleParams()
    assert DRY_CALIBRATED.dynamics_array()[6] == VehicleParams().relaxation_length_m


def test_calibrated_model_lies_below_the_linear_bicycle_model():
    raw = LateralLoadModel.from_vehicle()
    for v in (5.0, 10.0, 20.0, 30.0):
        assert DRY_CALIBRATED.stiffness_nm_per_rad(v) < raw.stiffness_nm_per_rad(v)


@pytest.mark.parametrize("speed_kph", [35.0, 80.0])
def test_dry_reads_one_where_drivers_are(speed_kph):
    d = run_estimate("dry", speed_kph, duration_s=15.0).to_dict()
    assert d["true_stiffness_ratio"] == pytest.approx(1.0, abs=0.05)


def test_other_vehicles_get_their_own_bicycle_model():
    heavy = VehicleParams(mass_kg=2200.0)
    assert default_load_model(heavy) == LateralLoadModel.from_vehicle(heavy)
    assert SbwConfig().lateral_load() is DRY_CALIBRATED
    assert np.isfinite(default_load_model(heavy).stiffness_nm_per_rad(20.0))
