"""Comparing with a recording made on another machine: within a stated tolerance per column.

A recording (``tests/envs/data/env_golden.json``,
``tests/sbw_eval/data/kernel_reference.npz``) was made on one machine; the
same code on another x86-64 machine may round differently in the last bits:
numba compiles the loop for the host CPU (``NUMBA_CPU_NAME``), and scipy's
LAPACK goes through OpenBLAS, whose kernel is picked per CPU
(``OPENBLAS_CORETYPE``).  A float sample ``got`` of a column matches the
recorded ``want`` when

    |got − want| ≤ REL_TOL · (|want| + max |want over the column|)

with :data:`REL_TOL` = 1e-12: relative 1e-12 of the value, and, as an
absolute floor for samples near 0, 1e-12 of the column's largest magnitude
(an ulp of a state variable propagates as an error relative to the signal's
size, not to its momentary value at a zero crossing).  NaN matches NaN only;
integers, flags and strings must be equal.  Measured (docs/testing.md): the
largest difference between the four settings of ``OPENBLAS_CORETYPE``
unset/``Haswell``/``SkylakeX`` and ``NUMBA_CPU_NAME=generic`` is 5.5e-14 of a
column's scale, 18 times inside the tolerance.

Same-machine determinism is not tested here: two runs in one test session
must give identical bytes, and the tests that say so compare bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

REL_TOL = 1e-12
"""Relative tolerance of a recorded float, of the value and of its column's largest magnitude."""


def column_mismatch(got: Any, want: Any) -> str | None:
    """Why the column ``got`` does not match the recorded ``want`` (``None``: it matches)."""
    g, w = np.asarray(got), np.asarray(want)
    if g.shape != w.shape:
        return f"shape {g.shape}, recorded {w.shape}"
    if w.dtype.kind != "f" or g.dtype.kind != "f":
        bad = np.flatnonzero(g != w)
        return None if bad.size == 0 else f"sample {bad[0]}: {g[bad[0]]!r}, recorded {w[bad[0]]!r}"
    g, w = g.astype(np.float64), w.astype(np.float64)
    nan_g, nan_w = np.isnan(g), np.isnan(w)
    if (nan_g != nan_w).any():
        k = int(np.flatnonzero(nan_g != nan_w)[0])
        return f"sample {k}: {g[k]!r}, recorded {w[k]!r}"
    finite = ~nan_w
    if not finite.any():
        return None
    scale = float(np.max(np.abs(w[finite])))
    with np.errstate(invalid="ignore"):
        excess = np.abs(g - w) - REL_TOL * (np.abs(w) + scale)
    excess[~finite] = -1.0
    excess[finite & (g == w)] = -1.0  # equal infinities
    if (excess > 0).any():
        k = int(np.argmax(excess))
        return (
            f"sample {k}: {g[k]!r}, recorded {w[k]!r} (|Δ| = {abs(g[k] - w[k]):.3g}, "
            f"allowed {REL_TOL * (abs(w[k]) + scale):.3g})"
        )
    return None


def rows_to_columns(rows: Sequence[dict[str, Any]]) -> dict[str, list[Any]]:
    """A list of ``info`` dicts as one list per key (``None`` as NaN in a float column)."""
    keys = list(dict.fromkeys(k for row in rows for k in row))
    out: dict[str, list[Any]] = {}
    for key in keys:
        values = [row.get(key) for row in rows]
        if any(isinstance(v, float) for v in values) and all(
            v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values
        ):
            out[key] = [np.nan if v is None else float(v) for v in values]
        else:
            out[key] = [repr(v) for v in values]
    return out
