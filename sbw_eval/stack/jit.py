"""The one place that decides how the per-sample math is compiled.

All hot-path functions are decorated with :func:`njit`: numba's ``njit`` with
``cache=True`` and ``fastmath={"contract"}``, i.e. floating-point contraction only
(``a*b + c`` may become one fused multiply-add, which shortens the Horner and
dot-product chains of the 1 kHz loop); no assumption about NaN or infinity
is made, so the divergence checks and ``tan α = ±inf`` stay exact.  Setting
``NUMBA_DISABLE_JIT=1`` runs the very same functions as plain Python, which is
how tests debug them.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

NO_NRT: dict[str, Any] = {"_nrt": False}
"""numba's option compiling a function without reference counting (``_nrt``, not in
numba's typed signature of ``njit``)."""
WITH_NRT: dict[str, Any] = {"_nrt": True}
"""numba's option compiling a function with reference counting even where its
caller has none (a caller's setting is inherited otherwise)."""


def njit(func: F) -> F:
    """Compile ``func`` with numba in nopython mode (FMA contraction), caching the code.

    Parameters
    ----------
    func
        A function over floats, ints and NumPy arrays only.

    Returns
    -------
    Callable
        The compiled dispatcher (or ``func`` itself under ``NUMBA_DISABLE_JIT=1``).
    """
    return numba.njit(cache=True, fastmath={"contract"})(func)  # type: ignore[return-value]


def njit_parallel(func: F) -> F:
    """Like :func:`njit`, with ``parallel=True`` so ``numba.prange`` loops run on all cores."""
    return numba.njit(cache=True, parallel=True, fastmath={"contract"})(func)  # type: ignore[return-value]


def njit_borrowed(func: F) -> F:
    """Like :func:`njit`, compiled without NRT reference counting (``_nrt=False``).

    For a loop over views of arrays that its caller holds for the whole call:
    numba otherwise increments and decrements the owner's reference count
    (an atomic operation behind an opaque call) for every view a step binds,
    many times per sample.  Such a function may not allocate or return an
    array; the functions it calls inherit the setting unless they set it
    (numba compiles each signature once, with the settings of its first
    caller, so they must not allocate either).  The arithmetic is unchanged.
    """
    return numba.njit(cache=True, fastmath={"contract"}, **NO_NRT)(func)


def serial_twin(func: F, name: str) -> F:
    """A single-threaded compilation of a :func:`njit_parallel` function.

    ``prange`` loops run as plain loops.  One scenario per call (an
    environment advancing one car per driver decision) gains nothing from
    threads, and a parallel launch costs microseconds on an idle machine and
    milliseconds on a loaded one, where its worker threads wait for cores.

    Parameters
    ----------
    func
        The parallel dispatcher (or, under ``NUMBA_DISABLE_JIT=1``, the plain
        function, which is returned as it is).
    name
        Name of the twin; numba's on-disk cache is keyed by the function's
        qualified name, so the twin must not share the original's.
    """
    py_func = getattr(func, "py_func", None)
    if py_func is None:
        return func
    twin = types.FunctionType(
        py_func.__code__, py_func.__globals__, name, py_func.__defaults__, py_func.__closure__
    )
    twin.__qualname__ = name
    twin.__doc__ = py_func.__doc__
    twin.__module__ = py_func.__module__
    return njit(twin)  # type: ignore[return-value]


def njit_step(func: F) -> F:
    """Like :func:`njit_borrowed`, inlined into its caller by numba (``inline="always"``).

    For the kernel's named per-sample steps: the loop that calls them compiles
    to the same code as one long body would (no call overhead).  Inlined, a
    step binds its array arguments to new variables, which numba reference
    counts; in the kernel's loop (:func:`njit_borrowed`) that costs nothing.
    Called on their own (the Python reference loop calls them) the steps are
    compiled without reference counting too, so the functions they call are
    compiled without it whichever caller comes first.
    """
    return numba.njit(cache=True, fastmath={"contract"}, inline="always", **NO_NRT)(func)
