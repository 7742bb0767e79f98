"""`estimate`'s errors: a near-zero or unknown truth gives no relative error, with a reason."""

from __future__ import annotations

import math

import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.studies.road_estimate import relative_error, run_estimate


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


@pytest.mark.slow
def test_step_to_ice_ends_in_a_result() -> None:
    d = run_estimate("ice", 80.0, duration_s=40.0, step_from="dry").to_dict()
    assert d["relative_error"] is None and d["relative_error_reason"]
    assert d["tracking_90_time_s"] is None or d["tracking_90_time_s"] >= 0.0
