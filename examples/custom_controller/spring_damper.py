"""A spring–damper feel: the smallest useful feel controller of one's own.

The hand-wheel torque is a linear spring on the sensed angle, a viscous
damper and a smoothed Coulomb friction on the filtered rate, plus the
library's dead-zone virtual spring towards the sensed rack steer so that the
road still reaches the hands (curbs, gravel)::

    T = k θ_sen + c ω_IIR + F sat(ω_IIR / ε) + k_v dz(θ_sen − θ_r,sen, θ_z)

It uses neither the steering model nor the parameter update: a fixed
impedance, the simplest baseline a chassis engineer compares against.

Two forms of the same law are given: :data:`SPRING_DAMPER` compiled (numba,
runs inside the compiled kernel at the built-in speed) and
:data:`SPRING_DAMPER_PYTHON` in plain Python (for prototyping: the same
numbers, much slower).  Refer to them from a scenario file as
``controller = "examples.custom_controller.spring_damper:SPRING_DAMPER"``
(run from the project root).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from sbw_eval.errors import ParameterError
from sbw_eval.stack.controllers import (
    SIG_OMEGA_IIR,
    SIG_RACK_SEN,
    SIG_THETA_SEN,
    FeelController,
)
from sbw_eval.stack.feel import virtual_spring_torque


@dataclass(frozen=True, kw_only=True)
class SpringDamperParams:
    """Spring–damper feel.

    Attributes
    ----------
    stiffness_nm_per_rad
        ``k`` [N·m/rad], ≥ 0.
    damping_nms_per_rad
        ``c`` [N·m·s/rad], ≥ 0.
    friction_nm
        ``F`` [N·m], ≥ 0.
    friction_velocity_rad_s
        ``ε`` of the smoothed sign [rad/s], > 0.
    road_stiffness_nm_per_rad
        ``k_v`` of the virtual spring to the rack [N·m/rad], ≥ 0.
    road_dead_zone_rad
        ``θ_z`` [rad], ≥ 0.
    """

    stiffness_nm_per_rad: float = 3.0
    damping_nms_per_rad: float = 0.25
    friction_nm: float = 0.3
    friction_velocity_rad_s: float = 0.2
    road_stiffness_nm_per_rad: float = 10.0
    road_dead_zone_rad: float = 0.0175

    def __post_init__(self) -> None:
        for name in ("stiffness_nm_per_rad", "damping_nms_per_rad", "friction_nm",
                     "road_stiffness_nm_per_rad", "road_dead_zone_rad"):  # fmt: skip
            if not getattr(self, name) >= 0.0:
                raise ParameterError(name, f"must be >= 0, got {getattr(self, name)}")
        if not self.friction_velocity_rad_s > 0.0:
            raise ParameterError("friction_velocity_rad_s", "must be > 0")


def spring_damper_step(
    sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray, p: np.ndarray, x: np.ndarray
) -> tuple[float, float, float]:
    """One sample of the spring–damper feel [N·m]: (torque, impedance part, road part)."""
    theta = sig[SIG_THETA_SEN]
    omega = sig[SIG_OMEGA_IIR]
    s = omega / p[3]
    s = min(1.0, max(-1.0, s))
    t_imp = p[0] * theta + p[1] * omega + p[2] * s
    t_road = virtual_spring_torque(theta, sig[SIG_RACK_SEN], p[4], p[5])  # the library's (6.8)
    return t_imp + t_road, t_imp, t_road


SPRING_DAMPER = FeelController(
    name="spring-damper",
    step=numba.njit(cache=True)(spring_damper_step),
    params=SpringDamperParams(),
    description="linear spring + damper + friction, virtual spring to the rack (example)",
)
"""The compiled controller (the step is a numba dispatcher)."""
SPRING_DAMPER_PYTHON = FeelController(
    name="spring-damper-python",
    step=spring_damper_step,
    params=SpringDamperParams(),
    description="the same law in plain Python (prototyping)",
)
"""The same law uncompiled: the kernel runs as Python around it."""
