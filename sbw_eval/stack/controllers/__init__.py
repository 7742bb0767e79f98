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
from pathlib import Path

from sbw_eval.errors import ParameterError
from sbw_eval.stack.controllers.interface import (
    MAX_PARAMS,
    MAX_STATE,
    N_SIG,
    SIG_A_SUM,
    SIG_B_SUM,
    SIG_F_SEN,
    SIG_NAMES,
    SIG_OMEGA_IIR,
    SIG_RACK_ACCEL,
    SIG_RACK_MOTOR_PREV,
    SIG_RACK_OMEGA,
    SIG_RACK_SEN,
    SIG_SAMPLE_TIME,
    SIG_SPEED_MPS,
    SIG_THETA0,
    SIG_THETA_SEN,
    SIG_TORQUE_SEN,
    FeelController,
    TorqueSensorParams,
)

__all__ = [
    "MAX_PARAMS",
    "MAX_STATE",
    "N_SIG",
    "SIG_A_SUM",
    "SIG_B_SUM",
    "SIG_F_SEN",
    "SIG_NAMES",
    "SIG_OMEGA_IIR",
    "SIG_RACK_ACCEL",
    "SIG_RACK_MOTOR_PREV",
    "SIG_RACK_OMEGA",
    "SIG_RACK_SEN",
    "SIG_SAMPLE_TIME",
    "SIG_SPEED_MPS",
    "SIG_THETA0",
    "SIG_THETA_SEN",
    "SIG_TORQUE_SEN",
    "FeelController",
    "TorqueSensorParams",
    "declared_name",
    "is_import_path",
    "known",
    "resolve",
]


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
