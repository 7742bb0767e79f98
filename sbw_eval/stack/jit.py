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

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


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
