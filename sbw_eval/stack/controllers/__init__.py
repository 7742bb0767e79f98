"""Feel controllers as plug-ins: the interface, the built-ins and import-path resolution.

A feel controller turns the measured hand-wheel and rack signals of one 1 kHz
sample into the hand-wheel motor torque command.  It is described by a
:class:`FeelController`:

* ``name`` — how scenarios, sweeps, the envs and the CLI refer to it;
* ``params`` — a frozen parameter dataclass (validated on construction);
* ``parameters(config)`` — the float vector the step receives as ``p``
  (at most :data:`MAX_PARAMS` entries), by default the dataclass's fields in
  order (or its ``as_array()``);
* ``state_size`` and ``initial_state`` — its own state ``x`` (at most
  :data:`MAX_STATE` floats), carried between samples and between calls;
* flags: ``uses_update`` (the passivity-based parameter update (6.2)–(6.6)
  runs and its ρ reach the step; otherwise ρ stays at the fixed design),
  ``adapts_rack_stiffness`` (the rack position control adapts ``k̂_r`` by
  (4.10); ``False`` holds it at 0 so a tracking error carries the feel),
  ``uses_torque_sensor`` (the column-torque sensor is evaluated),
  ``renders_steering_model`` (the torque renders the whole steering model of
  chapter 3, so the passivity margins (5.33a)/(5.35) describe it; reports
  leave the margins empty for the others);
* ``step`` — the per-sample law::

      step(sig, a, b, rho, p, x) -> (torque_nm, model_part_nm, spring_part_nm)

  over float64 arrays: ``sig`` the signals of this sample (indices ``SIG_*``
  below), ``a`` and ``b`` the steering-model coefficients at the current
  speed (3.6), ``rho`` the update ratios ``(ρ_d, ρ_f, ρ_k)``, ``p`` the
  parameter vector and ``x`` the controller state, advanced in place.  It
  returns the torque command and its two parts for the history (``T_f``
  and ``T_add,d`` of (6.9); a law without such a split returns
  ``(T, T, 0)``).

A ``step`` compiled with :func:`sbw_eval.stack.jit.njit` (or ``numba.njit``)
runs inside the compiled kernel: :func:`sbw_eval.stack.kernel.kernel_for`
compiles a copy of the kernel whose command step calls it directly (a
compiled call), once per controller and process (a user's kernel is not cached
on disk: the first run of a process pays its compilation).  A plain-Python
``step`` runs the same kernel source uncompiled around it — the same
numbers, about 48× slower per sample than the same law compiled (the
measurement in ``docs/guide/controllers.md``), for prototyping.

A user's controller is referred to by import path ``"package.module:Name"``
where ``Name`` is a :class:`FeelController` or a factory: a function defined
in that module, taking no argument and annotated ``-> FeelController``
(nothing else is called: :mod:`sbw_eval.stack.controllers.plugin`); the
module is imported with the working directory on the path (run from the
project root).  A plug-in that fails — at import, in its factory, its fields,
``parameters()`` or a step — fails with one line naming it and the cause
(``docs/plugins.md``).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sbw_eval.errors import ParameterError

if TYPE_CHECKING:
    from sbw_eval.stack.simulate import SbwConfig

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
        for flag in ("uses_update", "adapts_rack_stiffness", "uses_torque_sensor"):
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


def is_import_path(name: str) -> bool:
    """Whether ``name`` has the form ``package.module:Name``."""
    mod, sep, attr = name.partition(":")
    return bool(
        sep and mod and attr.isidentifier() and all(p.isidentifier() for p in mod.split("."))
    )


_RESOLVED: dict[str, FeelController] = {}
_DECLARED: dict[str, str] = {}


def resolve(name: str) -> FeelController:
    """The controller of a built-in name or an import path ``package.module:Name``.

    Raises
    ------
    ParameterError
        Unknown built-in or malformed path; a module that cannot be imported
        (no such module, a syntax error, an exception at import: named); an
        attribute that is missing, or neither a :class:`FeelController` nor
        the factory form (refused before anything is called); a factory that
        raises or returns something else; fields of the wrong type or range.
    """
    from sbw_eval.stack.controllers.builtin import BUILT_INS
    from sbw_eval.stack.controllers.plugin import (
        call_factory,
        check_factory,
        import_plugin_module,
        plugin_error,
    )

    if name in BUILT_INS:
        return BUILT_INS[name]
    if name in _RESOLVED:
        return _RESOLVED[name]
    if not is_import_path(name):
        raise ParameterError(
            "controller",
            f"must be one of {list(BUILT_INS)} or an import path 'package.module:Name', "
            f"got {name!r}",
        )
    mod_name, _, attr = name.partition(":")
    cwd = str(Path.cwd())
    if cwd not in sys.path:
        sys.path.append(cwd)  # a user's package next to the scenario, run from its root
    module = import_plugin_module(name, mod_name)
    if not hasattr(module, attr):
        raise plugin_error(name, f"module {mod_name!r} has no attribute {attr!r}")
    obj = getattr(module, attr)
    if not isinstance(obj, FeelController):
        check_factory(name, module, obj, FeelController)  # the type, before any call
        obj = call_factory(name, obj)
        if not isinstance(obj, FeelController):
            raise plugin_error(
                name, f"the factory returned a {type(obj).__name__}, not a FeelController"
            )
    _DECLARED[name] = obj.name
    try:
        obj = dataclasses.replace(obj, name=name)  # validates the fields again
    except ParameterError as exc:
        raise plugin_error(name, str(exc)) from None
    _RESOLVED[name] = obj
    return obj


def declared_name(name: str) -> str:
    """The name a controller declares (a plug-in's own ``name``, not its import path).

    Raises
    ------
    ParameterError
        As :func:`resolve`.
    """
    resolve(name)
    return _DECLARED.get(name, name)


def known(name: str) -> bool:
    """Whether ``name`` resolves (a built-in or an importable controller path)."""
    try:
        resolve(name)
    except ParameterError:
        return False
    return True
