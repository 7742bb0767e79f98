"""Weave, then straight: the excitation gate holds the estimate and the rendering."""

import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.studies.gate_grid import GatePoint
from sbw_eval.studies.weave_straight import run_weave_straight


@pytest.mark.slow
def test_a_straight_after_a_weave_moves_the_estimate_by_under_2_percent():
    gated = run_weave_straight("dry", 35.0, weave_s=20.0, straight_s=60.0)
    assert gated.max_move["stiffness_ratio"] < 0.02  # the target (0.016 % measured)
    assert gated.max_move["rho_k"] < 0.02 and gated.max_move["rho_d"] < 0.02
    assert 0.0 < gated.excited_fraction < 0.1  # open only while the weave's swing fades


@pytest.mark.slow
def test_lane_keeping_on_a_snowy_highway_no_longer_drags_the_estimate():
    """The model-based stand-in for the learned driver on a straight snow highway.

    Measured from one excitation window after the stop: at 110 km/h the load dynamics'
    estimate ripples by ±0.75 % over the weave's cycle (0.701-0.716 in its last one) and
    the gate's window still takes in the last half-cycle after the stop (0.709 → 0.715 in
    0.25 s, ρ_k, which the tank (U.4) held at 0.705 at the stop, with it: 0.96 % and 1.5 %
    from the stop); from 20.5 s to the end of the straight the gated estimate moves 0.13 %.
    """
    kwargs = {"weave_s": 20.0, "straight_s": 60.0, "lane_keeping_deg": 0.5, "settle_s": 0.5}
    free = run_weave_straight("snow", 110.0, gate=False, **kwargs)
    gated = run_weave_straight("snow", 110.0, **kwargs)
    assert free.max_move["stiffness_ratio"] > 0.05  # without the gate it drags (11 %)
    assert gated.max_move["stiffness_ratio"] < 0.01
    assert gated.max_move["rho_k"] < 0.01
    # from the stop itself, the bound on a straight after a weave: within 2 %
    at_stop = run_weave_straight("snow", 110.0, **{**kwargs, "settle_s": 0.0})
    assert at_stop.max_move["stiffness_ratio"] < 0.02
    assert at_stop.max_move["rho_k"] < 0.02


def test_bad_arguments_are_refused_naming_the_field():
    with pytest.raises(ParameterError, match="lane_keeping_deg"):
        run_weave_straight(lane_keeping_deg=9.0)
    with pytest.raises(ParameterError, match="straight_s"):
        run_weave_straight(straight_s=0.0)
    with pytest.raises(ParameterError, match="settle_s"):
        run_weave_straight(straight_s=1.0, settle_s=0.6)


def test_the_grid_variants_set_the_gate_and_the_hold():
    p = {"controller": "proposed", "rate_hz": 250, "resolution_deg": 0.1, "surface": "dry"}
    before = GatePoint(speed_kph=20.0, variant="before", **p).config()
    assert before.estimator.excitation_threshold_rad == 0.0 and not before.update.hold
    held = GatePoint(speed_kph=20.0, variant="gate+hold", **p).config()  # unstable: held
    assert held.update.hold and held.estimator.excitation_threshold_rad == 0.01
    assert not GatePoint(speed_kph=20.0, variant="gate", **p).config().update.hold
