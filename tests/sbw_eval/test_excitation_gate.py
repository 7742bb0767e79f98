"""No update without information, in the closed loop (issue 21, item 3)."""

from __future__ import annotations

import numpy as np
import pytest

from sbw_eval.stack.estimator import EstimatorParams
from sbw_eval.stack.simulate import SbwInputs, simulate
from sbw_eval.studies.road_estimate import run_estimate, study_config, weave_inputs


@pytest.mark.slow
def test_a_long_weave_keeps_the_rendered_damping():
    d = run_estimate("dry", 35.0, duration_s=120.0).to_dict()
    assert d["rho_d_final"] >= 0.94
    assert abs(d["relative_error"]) < 0.03


@pytest.mark.slow
@pytest.mark.parametrize("mu", [0.85, 0.3])
def test_a_straight_after_a_weave_holds_the_estimate_and_the_update(mu):
    weave = weave_inputs(35.0, mu, 80.0)
    t = np.arange(80_000) * 1e-3
    target = np.where(t < 20.0, weave.target_angle_rad, 0.0)  # 6 whole cycles, then straight
    df = simulate(
        study_config("proposed"),
        SbwInputs(duration_s=80.0, target_angle_rad=target, speed_mps=35.0 / 3.6, mu=mu),
    )
    est = df["est_stiffness_ratio"].to_numpy()
    at_stop = est[20_000]
    assert np.max(np.abs(est[20_000:] - at_stop)) <= 0.02 * at_stop
    late = t >= 30.0
    assert (
        df["est_excitation_rad"].to_numpy()[late] < EstimatorParams().excitation_threshold_rad
    ).all()
    rho = df[["rho_d", "rho_f", "rho_k"]].to_numpy()[late]
    np.testing.assert_array_equal(rho, np.broadcast_to(rho[0], rho.shape))  # the update holds
