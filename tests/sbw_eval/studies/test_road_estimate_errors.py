"""`estimate`'s errors: a near-zero or unknown truth gives no relative error, with a reason."""

from __future__ import annotations

import math

import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.studies.road_estimate import (
    REFERENCE_LAT_ACC_MPS2,
    relative_error,
    run_estimate,
    weave_amplitude_rad,
    weave_inputs,
)


def test_relative_error_of_a_normal_truth() -> None:
    out = relative_error(0.97, 1.0)
    assert out["relative_error"] == pytest.approx(-0.03)
    assert out["absolute_error"] == pytest.approx(-0.03)
    assert "relative_error_reason" not in out


@pytest.mark.parametrize("truth", [-0.005, 0.0, 0.0199])
def test_relative_error_below_the_floor_is_null_with_a_reason(truth: float) -> None:
    out = relative_error(0.07, truth)
    assert out["relative_error"] is None
    assert "floor" in out["relative_error_reason"]
    assert out["absolute_error"] == pytest.approx(0.07 - truth)


def test_relative_error_without_a_truth() -> None:
    out = relative_error(0.9, math.nan)
    assert out["relative_error"] is None and out["absolute_error"] is None
    assert "identifiable" in out["relative_error_reason"]


def test_weave_frequency_is_range_checked() -> None:
    with pytest.raises(ParameterError, match="weave_hz"):
        run_estimate("dry", 35.0, weave_hz=10.0)


@pytest.mark.parametrize("lat_acc", [0.0, 0.05, 9.0, math.nan, math.inf])
def test_weave_lateral_acceleration_is_range_checked(lat_acc: float) -> None:
    with pytest.raises(ParameterError, match="weave_lat_acc_mps2"):
        run_estimate("dry", 35.0, lat_acc_mps2=lat_acc)


def test_weave_amplitude_is_linear_in_the_lateral_acceleration() -> None:
    # the bicycle model's steady-state steer is linear in a_y: δ = (L / v² + K_us) a_y
    v = 110.0 / 3.6
    ref = weave_amplitude_rad(v)
    assert weave_amplitude_rad(v, lat_acc_mps2=REFERENCE_LAT_ACC_MPS2 / 4) == pytest.approx(
        ref / 4, rel=1e-12
    )
    soft = weave_inputs(110.0, 0.85, 10.0, lat_acc_mps2=1.0).target_angle_rad
    hard = weave_inputs(110.0, 0.85, 10.0, lat_acc_mps2=2.0).target_angle_rad
    assert float(abs(hard).max()) == pytest.approx(2.0 * float(abs(soft).max()), rel=1e-12)


@pytest.mark.slow
def test_a_gentler_weave_is_reported_as_run() -> None:
    d = run_estimate("dry", 80.0, duration_s=12.0, lat_acc_mps2=1.0).to_dict()
    assert d["weave_lat_acc_mps2"] == 1.0 and d["weave_hz"] == 0.3
    ref = run_estimate("dry", 80.0, duration_s=12.0).to_dict()
    # near the linear range the peak lateral acceleration scales with the amplitude:
    # 0.829 / 2.549 m/s² measured, against the amplitudes' 1 / 2.943
    ratio = d["max_lateral_acc_mps2"] / ref["max_lateral_acc_mps2"]
    assert ratio == pytest.approx(1.0 / REFERENCE_LAT_ACC_MPS2, rel=0.1)


@pytest.mark.slow
def test_step_to_ice_ends_in_a_result() -> None:
    d = run_estimate("ice", 80.0, duration_s=40.0, step_from="dry").to_dict()
    assert d["relative_error"] is None and d["relative_error_reason"]
    assert d["tracking_90_time_s"] is None or d["tracking_90_time_s"] >= 0.0
