"""``sbw-eval bench``: simulated seconds per wall-clock second, all in one run.

Measured: the Python/filterpy reference loop, the compiled kernel on one
scenario, and the compiled kernel batched over many scenarios (aggregate,
``prange`` over scenarios on every core).  Compilation is done before timing
and each figure is the best of ``repeats`` runs (the machine is shared and
noisy; the best run is the least disturbed).  Ratios taken in the same run are
the figures to compare; absolute values drift.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sbw_eval.stack import kernel as K
from sbw_eval.stack.simulate import SbwConfig, model_arrays, run_reference
from sbw_eval.stack.update import gamma_tables
from sbw_eval.studies.road_estimate import study_config, weave_inputs


def _kernel_rtf(cfg: SbwConfig, n: int, duration_s: float, repeats: int = 3) -> float:
    table = cfg.steering_table()
    inp = weave_inputs(35.0, 0.85, duration_s).array(cfg.sensor.sample_time_s)
    grid, a_full, b_full, scalars = model_arrays(table)
    row = cfg.config_row(table)
    g, ef, effd = gamma_tables(cfg.sensor, cfg.bounds)
    cfg_rows = np.ascontiguousarray(np.repeat(row[None, :], n, axis=0))
    inputs = np.ascontiguousarray(np.repeat(inp[None, :, :], n, axis=0))
    ef_n = np.repeat(ef[None, :], n, axis=0)
    effd_n = np.repeat(effd[None, :], n, axis=0)
    state = np.zeros((n, K.N_KSTATE))
    out = np.ones((n, inp.shape[0], K.N_OUT))  # touched: no page faults in the timing
    best = np.inf
    for _ in range(repeats):
        K.init_state(cfg_rows, np.zeros(n), inputs[:, 0, K.I_SPEED].copy(), g, ef_n, effd_n, state)
        start = time.perf_counter()
        K.run_sbw(cfg_rows, inputs, state, grid, a_full, b_full, scalars, g, ef_n, effd_n, out)
        best = min(best, time.perf_counter() - start)
    return n * duration_s / best


def run_bench(
    batch: int = 256, duration_s: float = 10.0, reference_s: float = 2.0
) -> dict[str, Any]:
    """Measure and return the ``bench --json`` object."""
    cfg = study_config()
    _kernel_rtf(cfg, 1, 0.01, 1)  # compile
    compiled = _kernel_rtf(cfg, 1, duration_s)
    batched = _kernel_rtf(cfg, batch, 2.0)
    run_reference(cfg, weave_inputs(35.0, 0.85, 0.2))  # warm the cached passivity tables
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        run_reference(cfg, weave_inputs(35.0, 0.85, reference_s))
        best = min(best, time.perf_counter() - start)
    reference = reference_s / best
    return {
        "reference_rtf": reference,
        "compiled_rtf": compiled,
        "batched_rtf": batched,
        "batch": batch,
        "compiled_over_reference": compiled / reference,
    }
