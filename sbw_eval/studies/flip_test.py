"""Flip test (Fig. 1.2): a torque step on the hand wheel, then hands off.

At constant speed (70 km/h in the text) the driver applies a torque step
``T_flip`` for ``hold_s`` — the wheel turns to where the feel balances it —
and lets go; the wheel then returns on its own.  Scored, after the release:

* ``overshoot_deg`` — largest swing past the centre, opposite to the side
  the wheel was turned to [deg];
* ``settling_time_s`` — time from the release until the wheel stays within
  the settling band of the centre moving slower than ``SETTLE_RATE_DPS``
  (``None`` if it never does).  The band is that of the return test
  (:func:`sbw_eval.studies.return_test.run_vehicle_return_test`): the target
  model's friction band at this speed (its largest remaining angle over the
  7.2 releases, where the plant's Coulomb friction holds the model's
  restoring torque) plus ``CONVERGED_TOLERANCE_DEG`` — a wheel that renders
  the target may rest anywhere inside it;
* ``peak_torque_nm`` — largest hand-wheel motor torque over the test [N·m];
* ``converged`` — whether it settled before the end.

The whole vehicle runs (:func:`sbw_eval.stack.simulate.simulate`); the
driver has no arm impedance, the torque step is the only input.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from sbw_eval.metrics.motion import overshoot_deg, remaining_angle_deg
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, simulate
from sbw_eval.studies.return_test import settling_band_deg
from sbw_eval.validation import in_range

SETTLE_RATE_DPS = 5.0
"""Settled: slower than this [deg/s] inside the band, from then to the end of the test."""


def run_flip_test(
    controller: str = "proposed",
    speed_kph: float = 70.0,
    *,
    torque_nm: float = 1.0,
    hold_s: float = 1.5,
    after_s: float = 4.5,
    config: SbwConfig | None = None,
) -> dict[str, Any]:
    """Run the flip test of one controller; returns the ``flip-test --json`` object.

    Parameters
    ----------
    controller
        Built-in name or ``package.module:Name``.
    speed_kph
        Vehicle speed [km/h], 10 … 200.
    torque_nm
        Driver torque of the step [N·m], (0, 20] (1 N·m turns the default car's
        wheel by about 25–30 deg at 70 km/h).
    hold_s, after_s
        Duration of the step and of the hands-off part [s].
    config
        Base configuration (controller and arm replaced); defaults when ``None``.
    """
    v = in_range("speed_kph", speed_kph, 10.0, 200.0)
    tq = in_range("torque_nm", torque_nm, 0.0, 20.0, low_open=True)
    hold = in_range("hold_s", hold_s, 0.1, 30.0)
    after = in_range("after_s", after_s, 1.0, 60.0)
    base = config if config is not None else SbwConfig()
    cfg = replace(
        base, controller=controller, arm_stiffness_nm_per_rad=0.0, arm_damping_nms_per_rad=0.0
    )
    t_s = cfg.sensor.sample_time_s
    n_hold = round(hold / t_s)
    n = n_hold + round(after / t_s)
    torque = np.zeros(n)
    torque[:n_hold] = tq
    df = simulate(cfg, SbwInputs(duration_s=n * t_s, driver_torque_nm=torque, speed_mps=v / 3.6))
    theta_rad = df["theta_rad"].to_numpy()
    theta = np.rad2deg(theta_rad)
    rate = np.rad2deg(df["omega_rad_s"].to_numpy())
    released = theta[n_hold:]
    side = np.sign(theta[n_hold - 1]) or 1.0
    band = settling_band_deg(v)
    outside = (np.abs(released) > band) | (np.abs(rate[n_hold:]) > SETTLE_RATE_DPS)
    idx = np.flatnonzero(outside)
    settled_at = 0 if idx.size == 0 else int(idx[-1]) + 1
    converged = bool(settled_at < released.size and df.attrs["diverged_at_s"] is None)
    return {
        "controller": controller,
        "speed_kph": v,
        "torque_nm": tq,
        "angle_at_release_deg": float(theta[n_hold - 1]),
        "overshoot_deg": overshoot_deg(theta_rad[n_hold:], side),
        "settling_band_deg": band,
        "remaining_angle_deg": remaining_angle_deg(theta_rad),
        "settling_time_s": float(settled_at * t_s) if converged else None,
        "peak_torque_nm": float(df["motor_torque_nm"].abs().max()),
        "converged": converged,
    }
