"""Every feel controller and actuator through the dissertation's tests, side by side.

The chapter-1 and chapter-2 claims next to the proposed controller, as the
main job (``sbw-eval demo``) prints and stores them (``controllers.json``):

* the hands-off **return test** at 80 km/h (7.2) of every built-in
  controller, and of the proposed controller on the ``geared`` and
  ``mr-damper`` actuators (:func:`sbw_eval.studies.return_test.run_vehicle_return_test`:
  ``converged``, the worst overshoot and remaining angle over the releases);
* the **flip test** at 70 km/h (Fig. 1.2) of every built-in controller
  (:func:`sbw_eval.studies.flip_test.run_flip_test`);
* the **torque hysteresis** of the proposed controller on a smooth road with
  the ``direct`` and the ``geared`` actuator (Fig. 2.3:
  :func:`sbw_eval.studies.compare_feel.run_compare_feel`, loop area of the
  torque–angle loop).

Nothing is tuned here: each study runs with its documented defaults.
"""

from __future__ import annotations

from typing import Any

from sbw_eval.studies.compare_feel import run_compare_feel
from sbw_eval.studies.flip_test import run_flip_test
from sbw_eval.studies.return_test import run_vehicle_return_test

CONTROLLERS = ("proposed", "rack-force", "position-error", "torque-feedback-smc", "admittance")
"""The built-in feel controllers compared."""

ACTUATED = (("proposed", "geared"), ("proposed", "mr-damper"))
"""Controller and actuator pairs whose return test is added to the direct-drive ones."""


def run_controller_comparison(
    return_speed_kph: float = 80.0, flip_speed_kph: float = 70.0
) -> dict[str, Any]:
    """Run the three comparisons; returns the object ``controllers.json`` holds.

    Parameters
    ----------
    return_speed_kph
        Speed of the return test [km/h] (80 in 7.2).
    flip_speed_kph
        Speed of the flip test [km/h] (70 in Fig. 1.2).

    Returns
    -------
    dict
        ``return_test``: rows of ``controller, actuator, converged,
        converged_releases, overshoot_deg, remaining_angle_deg``;
        ``flip_test``: rows of the ``flip-test --json`` keys;
        ``hysteresis``: rows of ``actuator, hysteresis_nm,
        hysteresis_area_nm_deg, torque_gradient_nm_per_deg``.
    """
    returns = []
    pairs = [(c, "direct") for c in CONTROLLERS] + list(ACTUATED)
    for controller, actuator in pairs:
        d = run_vehicle_return_test(controller, return_speed_kph, actuator=actuator).to_dict()
        returns.append(
            {
                "controller": controller,
                "actuator": actuator,
                "converged": d["converged"],
                "converged_releases": d["converged_releases"],
                "overshoot_deg": d["rendered"]["overshoot_deg"],
                "remaining_angle_deg": d["rendered"]["remaining_angle_deg"],
            }
        )
    flips = [run_flip_test(c, flip_speed_kph) for c in CONTROLLERS]
    hysteresis = []
    for actuator in ("direct", "geared"):
        feel = run_compare_feel("smooth", controllers=("proposed",), actuator=actuator)["proposed"]
        hysteresis.append(
            {
                "actuator": actuator,
                "hysteresis_nm": feel["hysteresis_nm"],
                "hysteresis_area_nm_deg": feel["hysteresis_area_nm_deg"],
                "torque_gradient_nm_per_deg": feel["torque_gradient_nm_per_deg"],
            }
        )
    return {
        "return_speed_kph": return_speed_kph,
        "flip_speed_kph": flip_speed_kph,
        "return_test": returns,
        "flip_test": flips,
        "hysteresis": hysteresis,
    }
