"""The feel-controller interface: signals, sizes, the torque sensor, :class:`FeelController`.

Described in :mod:`sbw_eval.stack.controllers`, which re-exports every name
here (plug-ins import them from there); kept apart so that the built-ins
(:mod:`~sbw_eval.stack.controllers.builtin`) import the interface, and the
package's :func:`~sbw_eval.stack.controllers.resolve` the built-ins, in one
direction only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sbw_eval.errors import ParameterError

SbwConfig = Any
"""What a controller's ``parameters`` receive: the vehicle's
:class:`sbw_eval.stack.config.SbwConfig` (typed loosely here, which sits below it:
the configuration resolves its controller, never the other way round)."""

MAX_PARAMS = 16
"""Most parameters a controller may have (configuration columns reserved)."""
MAX_STATE = 8
"""Most state entries a controller may have (state columns reserved)."""

# signals of one sample (the ``sig`` argument of a step) ---------------------------------
(SIG_THETA_SEN, SIG_OMEGA_IIR, SIG_THETA0, SIG_RACK_SEN, SIG_RACK_OMEGA, SIG_RACK_ACCEL,
 SIG_RACK_MOTOR_PREV, SIG_F_SEN, SIG_SPEED_MPS, SIG_SAMPLE_TIME, SIG_A_SUM, SIG_B_SUM,
 SIG_TORQUE_SEN) = range(13)  # fmt: skip
N_SIG = 13
SIG_NAMES = (
    "theta_sen_rad", "omega_iir_rad_s", "theta0_felt_rad", "rack_steer_sen_rad",
    "rack_omega_rad_s", "rack_accel_rad_s2", "rack_motor_torque_prev_nm",
    "f_sen_per_dps", "speed_mps", "sample_time_s", "stiffness_coeff_sum", "damping_coeff_sum",
    "torque_sensor_nm",
)  # fmt: skip
"""Meaning of ``sig[SIG_*]``: quantized hand-wheel angle (5.1a), IIR velocity (5.3),
elastic equilibrium after the speed fade (3.10), sensed rack steer and its filtered
velocity and acceleration (hand-wheel coordinates), the rack motor command of the previous
sample, the model's friction sensitivity, speed, sample time, the sums of the basis
coefficients ``Σ a_1..19`` and ``Σ b_1..30`` at this speed (for
:func:`sbw_eval.stack.steering_model.stiffness_torque_sum`), and the column-torque
sensor (:class:`TorqueSensorParams`; 0 without one)."""


@dataclass(frozen=True, kw_only=True)
class TorqueSensorParams:
    """Column-torque (torsion-bar) sensor, modelled like the angle sensor (5.1a).

    Attributes
    ----------
    resolution_nm
        Quantization ``Δ_T`` [N·m], > 0 (a 12-bit reading of ±10 N·m: 0.005).
    period_samples
        Update period [samples of the 1 kHz loop], ≥ 1; held in between.
    """

    resolution_nm: float = 0.005
    period_samples: int = 1

    def __post_init__(self) -> None:
        if not 0.0 < self.resolution_nm <= 1.0:
            raise ParameterError("resolution_nm", f"must be in (0, 1], got {self.resolution_nm}")
        if not 1 <= int(self.period_samples) <= 100 or self.period_samples != int(
            self.period_samples
        ):
            raise ParameterError("period_samples", "must be an integer in [1, 100]")


def _default_parameters(params: Any, config: SbwConfig) -> np.ndarray:
    as_array = getattr(params, "as_array", None)
    if callable(as_array):
        return np.asarray(as_array(), dtype=float)
    if params is None:
        return np.zeros(0)
    return np.array([float(v) for v in dataclasses.astuple(params)], dtype=float)


@dataclass(frozen=True, kw_only=True)
class FeelController:
    """A feel controller: parameters, state, flags and the per-sample step.

    Attributes
    ----------
    name
        Identifier (the import path for a user's controller is set on
        resolution).
    step
        ``step(sig, a, b, rho, p, x) -> (torque, model_part, spring_part)``
        [N·m]; see the module docstring.
    params
        Frozen parameter dataclass (or ``None``).
    state_size
        Entries of ``x``, ``0 … MAX_STATE``.
    initial_state
        ``x`` at the start of a run (zeros when empty).
    uses_update
        Whether the passivity-based parameter update runs.
    adapts_rack_stiffness
        Whether the rack control adapts ``k̂_r`` (4.10).
    uses_torque_sensor
        Whether the step reads ``SIG_TORQUE_SEN`` (the column-torque sensor is
        evaluated only then; 0 otherwise).
    renders_steering_model
        Whether the torque renders the whole steering model (3.6) with its
        stiffness, damping and friction, so that the passivity margins
        (5.33a) and (5.35) of the rendering apply to it.
    parameters
        ``parameters(params, config) -> array`` of at most ``MAX_PARAMS``
        floats; the dataclass fields by default.
    description
        One line for reports.
    """

    name: str
    step: Callable[..., tuple[float, float, float]]
    params: Any = None
    state_size: int = 0
    initial_state: Sequence[float] = ()
    uses_update: bool = False
    adapts_rack_stiffness: bool = True
    uses_torque_sensor: bool = False
    renders_steering_model: bool = False
    parameters: Callable[[Any, SbwConfig], np.ndarray] = field(default=_default_parameters)
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("name", f"must be a non-empty string, got {self.name!r}")
        if not callable(self.step):
            raise ParameterError("step", f"must be callable, got {type(self.step).__name__}")
        if not callable(self.parameters):
            raise ParameterError(
                "parameters", f"must be callable, got {type(self.parameters).__name__}"
            )
        size = self.state_size
        if isinstance(size, bool) or not isinstance(size, int | np.integer):
            raise ParameterError(
                "state_size", f"must be an integer in [0, {MAX_STATE}], got {size!r}"
            )
        if not 0 <= size <= MAX_STATE:
            raise ParameterError("state_size", f"must be in [0, {MAX_STATE}], got {size}")
        for flag in (
            "uses_update", "adapts_rack_stiffness", "uses_torque_sensor",
            "renders_steering_model",
        ):  # fmt: skip
            value = getattr(self, flag)
            if not isinstance(value, bool | np.bool_):
                raise ParameterError(flag, f"must be true or false (a bool), got {value!r}")
        if not isinstance(self.description, str):
            raise ParameterError("description", f"must be a string, got {self.description!r}")
        try:
            initial = np.asarray(self.initial_state, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ParameterError(
                "initial_state", f"must be numbers, got {self.initial_state!r}"
            ) from None
        if initial.size not in (0, size):
            raise ParameterError("initial_state", f"must have {size} entries or none")
        if not np.all(np.isfinite(initial)):
            raise ParameterError("initial_state", "must be finite")
        if self.params is not None and not dataclasses.is_dataclass(self.params):
            raise ParameterError("params", "must be a (frozen) dataclass instance or None")

    @property
    def compiled(self) -> bool:
        """Whether ``step`` is a numba dispatcher (runs inside the compiled kernel)."""
        return hasattr(self.step, "py_func")

    def parameter_vector(self, config: SbwConfig) -> np.ndarray:
        """The ``p`` of the step for ``config``; rejects too many or non-finite values."""
        from sbw_eval.stack.controllers.plugin import describe, plugin_error

        try:
            raw = self.parameters(self.params, config)
        except (Exception, SystemExit) as exc:
            raise plugin_error(self.name, f"parameters() raised {describe(exc)}") from None
        try:
            p = np.asarray(raw, dtype=float).ravel()
        except (TypeError, ValueError):
            raise plugin_error(
                self.name, f"parameters() must return numbers, got {type(raw).__name__}"
            ) from None
        if p.size > MAX_PARAMS:
            raise ParameterError(
                "params", f"{self.name}: at most {MAX_PARAMS} values, got {p.size}"
            )
        if not np.all(np.isfinite(p)):
            raise ParameterError("params", f"{self.name}: values must be finite")
        return p

    def state_vector(self) -> np.ndarray:
        """``x`` at the start of a run."""
        x = np.zeros(self.state_size)
        initial = np.asarray(self.initial_state, dtype=float).ravel()
        if initial.size:
            x[:] = initial
        return x
