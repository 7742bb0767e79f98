import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.studies.return_test import RELEASE_ANGLES_DEG, run_return_test


@pytest.fixture(scope="module")
def result():
    return run_return_test(80.0)


def test_release_angles_are_60_down_to_5():
    assert RELEASE_ANGLES_DEG == tuple(float(a) for a in range(60, 0, -5))


@pytest.mark.slow
def test_rendering_costs_between_zero_and_25_percent(result):
    d = result.to_dict()
    assert d["target"]["overshoot_deg"] > 5.0
    assert d["target"]["remaining_angle_deg"] > 1.0
    assert 1.0 <= d["overshoot_ratio"] <= 1.25
    assert 1.0 <= d["remaining_angle_ratio"] <= 1.25


@pytest.mark.slow  # the fixture runs the hand-wheel loop (a kernel of its own)
def test_gamma_choice_is_passive(result):
    assert result.gamma_choice.result.passive


@pytest.mark.slow  # the fixture runs the hand-wheel loop (a kernel of its own)
def test_overshoot_grows_with_release_angle(result):
    rel = result.releases[result.releases["model"] == "target"].sort_values("release_deg")
    assert rel["overshoot_deg"].is_monotonic_increasing


@pytest.mark.parametrize("speed", [5.0, -1.0, float("nan"), 1e4])
def test_bad_speed(speed):
    with pytest.raises(ParameterError, match="speed_kph"):
        run_return_test(speed)
