"""A user's feel controller, contained: loading, checking and failing in one line.

A plug-in is untrusted code.  What this module guarantees (``docs/plugins.md``):

* **Nothing is called before its type is checked.**  ``package.module:Name``
  must name a :class:`~sbw_eval.stack.controllers.FeelController`, or a
  *factory*: a plain Python function defined in that module, taking no
  argument and annotated ``-> FeelController``.  Anything else (``os:abort``,
  ``sys:exit``, ``builtins:print``, a class, a lambda imported from elsewhere)
  is refused without being called.
* **Every failure is one line naming the plug-in and the cause**, raised as
  :class:`~sbw_eval.errors.ParameterError` on the field ``controller``
  (:func:`plugin_error`): the import (no such module, a syntax error, an
  exception raised at import), the factory, the flags and sizes
  (:class:`FeelController` validates its own fields), ``parameters()``, and
  every step (it raises, returns something other than three finite numbers,
  or writes outside its declared state).
* **A plug-in's standard output goes to standard error**
  (:func:`stdout_to_stderr`, around its import and factory here, around a
  whole run in :mod:`sbw_eval.batch.runner` and around a ``--json``
  command), so it never corrupts machine-readable output.

Step checks (:func:`checked_compiled_step`, :func:`check_step_output`,
:func:`guard_kernel_entry`): the step receives ``x`` as a view of exactly
``state_size`` entries; a compiled step is recompiled from its Python source
with numba's ``boundscheck=True``, so an index outside ``x`` (or any other
array it gets) raises ``IndexError`` instead of writing past it — numba does
not pass bounds checking on to the functions the step calls, so the kernel
also keeps the unused state cells after ``x`` at zero and checks them after
every kernel call (a write there by such a helper is caught; one further
away is not).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import inspect
import io
import math
import os
import re
import sys
import types
from collections.abc import Callable, Iterator
from typing import Any, TextIO

import numpy as np

from sbw_eval.errors import ParameterError, SbwError

MAX_MESSAGE_CHARS = 300
"""Longest cause quoted from a plug-in's own exception [characters]."""

FACTORY_RULE = (
    "allowed: a FeelController, or a function defined in that module taking no argument "
    "and annotated '-> FeelController'"
)
"""What a ``package.module:Name`` may name (quoted by the refusals)."""


class StepOutputError(Exception):
    """Raised by the kernel's adapter when a step's output is not three finite numbers."""


def one_line(text: str) -> str:
    """``text`` on one line (ANSI colours and runs of white space removed), shortened."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(text))
    text = " ".join(text.split())
    if len(text) > MAX_MESSAGE_CHARS:
        text = text[: MAX_MESSAGE_CHARS - 1] + "…"
    return text or "(no message)"


def plugin_error(name: str, cause: str) -> ParameterError:
    """The error of a failed plug-in: ``controller: 'NAME': CAUSE`` (one line)."""
    return ParameterError("controller", f"{name!r}: {one_line(cause)}")


def describe(exc: BaseException) -> str:
    """``Type: message`` of an exception a plug-in raised."""
    message = str(exc)
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


# ------------------------------------------------------------------ standard output
@functools.cache
def _libc() -> Any:
    """The C library of this process (``ctypes.CDLL(None)``), loaded once; ``None`` if none.

    Loading it costs a ``dlopen`` and a new handle object, twice per run
    (:func:`stdout_to_stderr` flushes before and after): kept, it costs the
    call alone.  The handle stays valid in a forked worker.
    """
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


def _flush_c_stdio() -> None:
    """Flush C's ``stdout`` buffer (numba's ``print`` in compiled code may write there)."""
    libc = _libc()
    if libc is not None:
        with contextlib.suppress(OSError, AttributeError, TypeError):
            libc.fflush(None)


_REDIRECT_DEPTH = 0


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[TextIO]:
    """Send what is printed meanwhile to standard error; yields the real standard output.

    Both levels are redirected: ``sys.stdout`` (Python's ``print``) and file
    descriptor 1 (C code, numba's ``print``, subprocesses), each restored on
    exit.  The stream yielded writes to the standard output as it was on
    entry: a command prints its JSON there.  Nested uses redirect once.
    """
    global _REDIRECT_DEPTH
    real = sys.stdout
    if _REDIRECT_DEPTH > 0:  # already redirected: the outer one holds the real stream
        _REDIRECT_DEPTH += 1
        try:
            yield real
        finally:
            _REDIRECT_DEPTH -= 1
        return
    with contextlib.suppress(ValueError, OSError, AttributeError):
        real.flush()
    _flush_c_stdio()
    try:
        real_fd = real.fileno()
    except (ValueError, OSError, AttributeError, io.UnsupportedOperation):
        real_fd = None  # a captured stream (tests): fd 1 is not where it writes
    saved = None
    with contextlib.suppress(OSError):
        saved = os.dup(1)
        os.dup2(2, 1)
    json_out: TextIO = real
    if real_fd == 1 and saved is not None:  # the stream of fd 1 now writes to stderr
        json_out = open(  # closed below
            os.dup(saved), "w", encoding=getattr(real, "encoding", None) or "utf-8"
        )
    sys.stdout = sys.stderr
    _REDIRECT_DEPTH += 1
    try:
        yield json_out
    finally:
        _REDIRECT_DEPTH -= 1
        with contextlib.suppress(ValueError, OSError):
            sys.stderr.flush()
        _flush_c_stdio()
        sys.stdout = real
        if json_out is not real:
            with contextlib.suppress(ValueError, OSError):
                json_out.close()
        if saved is not None:
            with contextlib.suppress(OSError):
                os.dup2(saved, 1)
            os.close(saved)


# ------------------------------------------------------------------ resolution
def import_plugin_module(name: str, module_name: str) -> types.ModuleType:
    """Import a plug-in's module; every failure is a :func:`plugin_error` naming the cause."""
    import importlib

    try:
        with stdout_to_stderr():
            return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if missing and (module_name == missing or module_name.startswith(missing + ".")):
            raise plugin_error(
                name,
                f"no module named {missing!r} (run from the folder that holds the package, "
                "or install it)",
            ) from None
        raise plugin_error(name, f"importing {module_name!r} failed: {describe(exc)}") from None
    except SyntaxError as exc:
        where = f"{exc.filename}, line {exc.lineno}" if exc.filename else module_name
        raise plugin_error(name, f"syntax error in {where}: {exc.msg}") from None
    except (Exception, SystemExit) as exc:
        raise plugin_error(name, f"{module_name!r} raised at import: {describe(exc)}") from None


def _names_feel_controller(annotation: Any, cls: type) -> bool:
    if annotation is cls:
        return True
    return isinstance(annotation, str) and annotation.rsplit(".", 1)[-1] == cls.__name__


def check_factory(name: str, module: types.ModuleType, obj: Any, cls: type) -> None:
    """Refuse, without calling it, anything but the documented factory form.

    The factory form: a plain Python function (not a builtin, class or other
    callable) defined in ``module`` itself, whose parameters all have
    defaults and whose return annotation is ``FeelController``.
    """
    if not isinstance(obj, types.FunctionType):
        raise plugin_error(name, f"is a {type(obj).__name__}, not a FeelController; {FACTORY_RULE}")
    if getattr(obj, "__module__", None) != module.__name__:
        raise plugin_error(
            name,
            f"is a function of {obj.__module__!r}, not of {module.__name__!r}; {FACTORY_RULE}",
        )
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):
        raise plugin_error(name, f"has no readable signature; {FACTORY_RULE}") from None
    required = [
        p.name
        for p in signature.parameters.values()
        if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]
    if required:
        raise plugin_error(name, f"takes arguments {required}; {FACTORY_RULE}")
    if not _names_feel_controller(obj.__annotations__.get("return"), cls):
        raise plugin_error(name, f"is a function not annotated '-> FeelController'; {FACTORY_RULE}")


def call_factory(name: str, factory: Callable[[], Any]) -> Any:
    """Call a checked factory; what it raises is a :func:`plugin_error`."""
    try:
        with stdout_to_stderr():
            return factory()
    except (Exception, SystemExit) as exc:
        raise plugin_error(name, f"the factory raised {describe(exc)}") from None


# ------------------------------------------------------------------ steps
def check_step_output(result: Any) -> tuple[float, float, float]:
    """A plain-Python step's result as three floats; otherwise :class:`StepOutputError`."""
    if not isinstance(result, tuple) or len(result) != 3:
        what = f"a {len(result)}-tuple" if isinstance(result, tuple) else type(result).__name__
        raise StepOutputError(f"must return (torque_nm, model_part_nm, spring_part_nm), got {what}")
    out = []
    for v in result:
        number = isinstance(v, int | float | np.integer | np.floating)
        if isinstance(v, bool | np.bool_) or not number:
            raise StepOutputError(
                f"must return three numbers (torque_nm, model_part_nm, spring_part_nm), got a "
                f"{type(v).__name__} among them"
            )
        f = float(v)
        if not math.isfinite(f):
            raise StepOutputError("returned a non-finite value (NaN or inf)")
        out.append(f)
    return out[0], out[1], out[2]


PLUGIN_BOUNDSCHECK = True
"""Whether a compiled plug-in step is recompiled with numba's ``boundscheck`` (see the module
docstring; the cost is measured in ``docs/plugins.md``)."""


def checked_compiled_step(name: str, step: Any) -> Any:
    """The compiled step recompiled with bounds checking, typed for the kernel's arrays.

    The step is compiled (here, before any kernel) for six C-contiguous
    float64 vectors, the arrays the kernel passes, and its return type must
    be a tuple of three integers or floats.

    Raises
    ------
    ParameterError
        The step does not compile for those arguments, or returns another type.
    """
    import numba
    from numba.core import types as nt

    options = {k: v for k, v in getattr(step, "targetoptions", {}).items() if k not in ("cache",)}
    options["nopython"] = True
    if PLUGIN_BOUNDSCHECK:
        options["boundscheck"] = True
    try:
        checked = numba.jit(**options)(step.py_func)
    except Exception as exc:  # numba refuses an option
        raise plugin_error(name, f"the step cannot be recompiled: {describe(exc)}") from None
    args = (nt.float64[::1],) * 6
    try:
        checked.compile(args)
    except Exception as exc:  # numba's TypingError and friends: several lines each
        lines = [ln for ln in str(exc).splitlines() if ln.strip()]
        detail = next(
            (ln for ln in lines if not ln.startswith(("Failed in", "During:", "File "))),
            lines[0] if lines else "",
        )
        raise plugin_error(
            name, f"the step does not compile for six float64 arrays: {detail}"
        ) from None
    returned = checked.overloads[args].signature.return_type
    parts: tuple[Any, ...] = tuple(getattr(returned, "types", ()))
    ok = (
        isinstance(returned, nt.BaseTuple)
        and len(parts) == 3
        and all(isinstance(t, nt.Integer | nt.Float) for t in parts)
    )
    if not ok:
        raise plugin_error(
            name,
            f"the step must return (torque_nm, model_part_nm, spring_part_nm) as three floats, "
            f"returns {returned}",
        )
    return checked


def guard_kernel_entry(
    name: str, entry: Callable[..., Any], state_size: int, max_state: int,
    state_of: Callable[[tuple[Any, ...]], np.ndarray],
) -> Callable[..., Any]:  # fmt: skip
    """A kernel entry point whose plug-in failures are one-line errors (:func:`plugin_error`).

    After each call the state cells ``x[state_size:max_state]`` (``state_of``
    picks them from the call's arguments, rows last) must still be zero:
    nothing but the step writes there.
    """

    def call(*args: Any) -> Any:
        try:
            result = entry(*args)
        except SbwError:
            raise
        except StepOutputError as exc:
            raise plugin_error(name, f"the step {exc}") from None
        except IndexError as exc:
            raise plugin_error(
                name,
                f"the step raised {describe(exc)} (an index outside x, which has state_size = "
                f"{state_size} entries, or outside another array)",
            ) from None
        except (Exception, SystemExit) as exc:
            raise plugin_error(name, f"the step raised {describe(exc)}") from None
        guards = state_of(args)[..., state_size:max_state]
        if guards.size and np.any(guards != 0.0):
            raise plugin_error(
                name,
                f"the step wrote outside its state (state_size = {state_size}; cells after x "
                "changed)",
            )
        return result

    call.__doc__ = getattr(entry, "__doc__", None)
    return call
