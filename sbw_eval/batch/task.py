"""One run, in a worker process or a Ray task: the function both engines call.

:func:`execute_run` runs one sweep row and stores its segment table and
history atomically (:mod:`sbw_eval.batch.files`); the engine then writes its
record (:mod:`sbw_eval.batch.records`).  :func:`payload` is what a worker is
sent: plain values and the run's resolved scenario, an immutable
:class:`~scenarios.schema.Scenario` that the batch validated when it loaded the
sweep (a user's file is validated once, there), so the worker does not validate
it again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sbw_eval.batch.files import (
    atomic_write,
    atomic_write_bytes,
    parquet_bytes,
    write_parquet_file,
)
from sbw_eval.batch.layout import tmp_dir_of
from scenarios.schema import Scenario
from scenarios.sweep import Run

_IN_MEMORY_HISTORY_SAMPLES = 20_000
"""Most kernel samples of a history whose stored file is built in memory (20 s at 1 kHz: one
row group of the 100 Hz stored table, about 0.3 MB); a longer one is streamed to disk."""
_BLAS_THREADS: list[Any] = []
"""The :func:`threadpoolctl.threadpool_limits` of this worker process, once set."""
_SETTLED: list[bool] = []
"""Whether this process's objects have been moved out of the collector's reach (once)."""


def _settle_after_first_run() -> None:
    """After a process's first run, freeze what it holds out of the cyclic collector (once).

    By then the worker has imported everything a run needs and built its
    per-process caches (compiled kernels, filter designs, the kept env):
    some 200,000 long-lived objects.  Left in the collector's oldest
    generation, they are scanned by every full collection, which a run's
    allocations trigger every few dozen runs — about 100 ms each, 2–3 ms
    per one-second run on average (docs/batch-engine.md).  :func:`gc.freeze`
    after one full collection moves them to the permanent generation; they
    are still freed by reference counting, and everything a later run
    allocates is collected as before.  The tables do not depend on it.
    """
    if not _SETTLED:
        import gc

        gc.collect()
        gc.freeze()
        _SETTLED.append(True)


def _one_blas_thread() -> None:
    """Limit the BLAS of numpy and scipy to one thread in this process (once).

    The workers are the batch's parallelism (one per core); a run's linear
    algebra is on matrices of 3 × 3 to a few thousand × 3 (the rack loop's
    exponentials and eigenvalues, the estimator's least squares), where
    OpenBLAS's thread hand-off costs more than the product: with its default
    pool (one thread per core) a one-second run cost 145 ms of CPU instead of
    44 ms, 70 % of it in ``scipy.linalg.expm`` of 3 × 3 matrices
    (docs/batch-engine.md).  The rack-loop analysis holds its own exponentials
    to one thread as well (:mod:`sbw_eval.stack.rack_loop`), so a run outside a
    batch does not pay them either; this limit keeps the rest of a worker's
    linear algebra off the other workers' cores.  The results do not depend on
    it (the tables are the same, tested).
    """
    if not _BLAS_THREADS:
        import scipy.linalg
        from threadpoolctl import threadpool_limits

        scipy.linalg.get_blas_funcs("gemm")  # scipy's BLAS loaded, so that the limit reaches it
        _BLAS_THREADS.append(threadpool_limits(limits=1, user_api="blas"))


def execute_run(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one sweep row and store its files.

    Called in a worker process (or a Ray task), whose BLAS it limits to one
    thread (:func:`_one_blas_thread`).  Exceptions propagate to the engine,
    which retries or records them.

    Returns
    -------
    dict
        ``run_id``, ``episode`` (the row), ``wall_s``, ``drive_cpu_s`` (CPU
        time of the driver's decisions and the env's steps [s],
        :class:`~sbw_eval.batch.runner.RunResult`) and ``files``: per stored
        file (``segments``, ``history``) its SHA-256, size and rows.
    """
    import pyarrow.parquet as pq

    from sbw_eval.batch.runner import run_scenario
    from sbw_eval.history import write_stored_history
    from scenarios.schema import scenario_from_dict

    _one_blas_thread()
    out = Path(payload["out_dir"])
    tmp = tmp_dir_of(out)
    run_id = payload["run_id"]
    scenario = payload["scenario"]
    if not isinstance(scenario, Scenario):  # its plain values (a dict): validated here
        scenario = scenario_from_dict(scenario, f"<run {run_id}>")
    result = run_scenario(scenario, run_id, payload["surface"])
    rows: list[int] = []  # the stored history is written a row group at a time
    segments = result.segments_table()  # what result.segments.to_parquet(index=False) writes

    def history(sink: Any) -> None:
        rows.append(write_stored_history(result.history, sink))

    def segment_table(sink: Any) -> None:
        pq.write_table(segments, sink, compression="snappy")

    # the segment table and a short run's history (one row group) built in memory and written
    # in one call (parquet_bytes); a longer history streamed through a buffered native file
    # (write_parquet_file), a row group at a time: the same bytes either way
    hist_path = out / "histories" / f"{run_id}.parquet"
    if result.history.samples.shape[0] <= _IN_MEMORY_HISTORY_SAMPLES:
        hist_file = atomic_write_bytes(hist_path, parquet_bytes(history), tmp)
    else:
        hist_file = atomic_write(hist_path, lambda p: write_parquet_file(p, history), tmp)
    seg_path = out / "runs" / f"{run_id}.segments.parquet"
    files = {
        "history": {**hist_file, "rows": rows[-1]},
        "segments": {
            **atomic_write_bytes(seg_path, parquet_bytes(segment_table), tmp),
            "rows": segments.num_rows,
        },
    }
    _settle_after_first_run()
    return {"run_id": run_id, "episode": result.episode, "wall_s": result.wall_s,
            "drive_cpu_s": result.drive_cpu_s, "files": files}  # fmt: skip


def payload(run: Run, out_dir: Path) -> dict[str, Any]:
    """What a worker is sent for ``run``: its id, surface, resolved scenario, batch folder.

    The scenario goes as the validated, frozen model the sweep was loaded into
    (pickled with the task: no second validation in the worker, about 0.4 ms
    of a one-second run, docs/batch-engine.md); :func:`execute_run` also takes
    its plain values (``Scenario.model_dump(mode="json")``), which it validates.
    """
    return {
        "run_id": run.run_id,
        "surface": run.surface,
        "scenario": run.scenario,
        "out_dir": str(out_dir),
    }
