"""Small validators shared by the parameter dataclasses and public functions.

Each raises :class:`sbw_eval.errors.ParameterError` naming the field and the
allowed range, so every component reports bad input the same way.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sbw_eval.errors import ParameterError


def finite(field: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number.

    Parameters
    ----------
    field
        Parameter name used in the error message.
    value
        The value to check.

    Returns
    -------
    float
        The value converted to ``float``.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ParameterError(field, f"must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ParameterError(field, f"must be finite, got {out!r}")
    return out


def in_range(
    field: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Check that ``value`` is finite and inside an interval.

    Parameters
    ----------
    field
        Parameter name used in the error message.
    value
        The value to check.
    low, high
        Interval bounds.
    low_open, high_open
        Whether the bound itself is excluded.

    Returns
    -------
    float
        The value converted to ``float``.
    """
    out = finite(field, value)
    below = out <= low if low_open else out < low
    above = out >= high if high_open else out > high
    if below or above:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise ParameterError(field, f"must be in {lo}{low:g}, {high:g}{hi}, got {out:g}")
    return out


def positive(field: str, value: Any) -> float:
    """Check that ``value`` is finite and strictly positive."""
    return in_range(field, value, 0.0, low_open=True)


def non_negative(field: str, value: Any) -> float:
    """Check that ``value`` is finite and not negative."""
    return in_range(field, value, 0.0)


def positive_int(field: str, value: Any, low: int = 1, high: int = 10**9) -> int:
    """Check that ``value`` is an integer in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ParameterError(field, f"must be an integer, got {value!r}")
    if not low <= int(value) <= high:
        raise ParameterError(field, f"must be in [{low}, {high}], got {value}")
    return int(value)


def finite_array(field: str, values: Any, ndim: int | None = None) -> npt.NDArray[np.float64]:
    """Return ``values`` as a float64 array, or raise if any entry is not finite.

    Parameters
    ----------
    field
        Parameter name used in the error message.
    values
        Array-like input.
    ndim
        Required number of dimensions, if any.
    """
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(field, f"must be an array of real numbers ({exc})") from None
    if ndim is not None and arr.ndim != ndim:
        raise ParameterError(field, f"must have {ndim} dimension(s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr.ravel()))[0])
        raise ParameterError(field, f"must be finite everywhere; entry {bad} is {arr.ravel()[bad]}")
    return arr


def output_file(field: str, value: str | Path | None) -> Path | None:
    """Check, before any work is done, that an output file can be written at ``value``.

    The folder must exist and take a new file (tried with a temporary file
    that is removed at once); an existing file must be a writable file.
    ``None`` (no file asked for) passes as ``None``.
    """
    if value is None:
        return None
    p = Path(value)
    if p.exists() and p.is_dir():
        raise ParameterError(field, f"{value} is a folder; give a file name")
    parent = p.parent
    for above in (parent, *parent.parents):
        if above.exists():
            if not above.is_dir():
                raise ParameterError(field, f"{value} is under {above}, which is a file")
            break
    if not parent.is_dir():
        raise ParameterError(field, f"folder {parent} does not exist")
    if p.exists() and not os.access(p, os.W_OK):
        raise ParameterError(field, f"{value} exists and is not writable")
    try:
        fd, probe = tempfile.mkstemp(prefix=".sbw-eval-probe-", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ParameterError(
            field, f"cannot write into folder {parent} ({err.strerror or err})"
        ) from None
    return p
