"""Model-based driver: near/far-point preview (Salvucci–Gray style) and a neuromuscular arm.

Two visual points drive the desired road-wheel angle (Salvucci & Gray 2004,
"A two-point visual control model of steering", Perception 33):

* the **far point** ``T_far`` ahead gives the road's curvature, which the
  driver anticipates with the steady-state steer of a single-track vehicle,
  ``δ_ff = (L + K_us v²) κ_far``;
* the **near point** ``T_near`` ahead gives the lateral error the car would
  have there, ``e = e_y + v T_near e_ψ``, corrected pure-pursuit style,
  ``δ_fb = −2 L e / (v T_near)²``.

The hand-wheel target ``N (δ_ff + δ_fb)`` goes through the arm of
:mod:`drivers.arm` (stiffness, damping, reflex delay, holding against the
felt torque).  Vehicle constants come from
:class:`sbw_eval.stack.vehicle.VehicleParams`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.arm import Arm, ArmParams
from envs.observation import (
    OBS_ANGLE,
    OBS_CURV_0,
    OBS_CURV_1,
    OBS_HEADING,
    OBS_MOTOR_TORQUE,
    OBS_OFFSET,
    OBS_RATE,
    OBS_SPEED,
)
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.validation import in_range, positive


class PreviewDriver:
    """Path-following driver with near/far-point preview and an arm.

    Parameters
    ----------
    near_s
        Preview time of the near point [s].
    far_weight
        Weight of the 1 s curvature preview against the current curvature in
        the far-point feedforward [-], 0 … 1.
    arm
        Arm impedance.
    vehicle
        Vehicle whose steady-state steer the driver has learned.
    decision_dt_s
        Time between decisions [s].
    weave_amplitude_rad, weave_frequency_hz
        A sinusoidal hand-wheel angle added to the path-following target
        [rad, Hz]: the lateral excitation the road estimator needs on a
        straight road (0 = none).
    """

    def __init__(
        self,
        near_s: float = 0.8,
        far_weight: float = 0.5,
        arm: ArmParams | None = None,
        vehicle: VehicleParams | None = None,
        decision_dt_s: float = 0.02,
        weave_amplitude_rad: float = 0.0,
        weave_frequency_hz: float = 0.3,
    ) -> None:
        self.near_s = in_range("near_s", near_s, 0.1, 5.0)
        self.far_weight = in_range("far_weight", far_weight, 0.0, 1.0)
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        self.arm = Arm(arm, positive("decision_dt_s", decision_dt_s))
        self.weave_amplitude_rad = in_range("weave_amplitude_rad", weave_amplitude_rad, 0.0, 2.0)
        self.weave_frequency_hz = in_range("weave_frequency_hz", weave_frequency_hz, 0.0, 5.0)
        self.steps = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the arm's delayed commands and restart the weave."""
        self.arm.reset()
        self.steps = 0

    def desired_angle_rad(self, obs: np.ndarray) -> float:
        """Hand-wheel angle the driver aims for [rad]."""
        p = self.vehicle
        v = max(float(obs[OBS_SPEED]), 1.0)
        kappa = (1.0 - self.far_weight) * float(obs[OBS_CURV_0]) + self.far_weight * float(
            obs[OBS_CURV_1]
        )
        delta_ff = (
            p.wheelbase_m + p.understeer_gradient_rad_s2_per_m() * v * v
        ) * kappa  # far point
        d = v * self.near_s
        e = float(obs[OBS_OFFSET]) + d * float(obs[OBS_HEADING])  # near-point lateral error
        delta_fb = -2.0 * p.wheelbase_m * e / (d * d)
        t_s = self.steps * self.arm.dt_s
        weave = self.weave_amplitude_rad * np.sin(2.0 * np.pi * self.weave_frequency_hz * t_s)
        return p.steering_ratio * (delta_ff + delta_fb) + weave

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Hand-wheel torque [N·m]."""
        self.steps += 1
        return self.arm.torque_nm(
            self.desired_angle_rad(obs), float(obs[OBS_ANGLE]), float(obs[OBS_RATE]),
            float(obs[OBS_MOTOR_TORQUE]),
        )  # fmt: skip
