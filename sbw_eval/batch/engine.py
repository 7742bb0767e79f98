"""``sbw-eval batch``: run an expanded sweep on a process pool or on Ray.

Guarantees:

* **Validation first**: the sweep and every scenario are loaded and checked,
  and the output folder is checked, before anything is created; a bad input
  writes nothing.
* **The folder is the batch's own**: a batch writes into an empty (or new)
  folder or into a batch folder of the *same* sweep (resume); a non-empty
  folder that is not a batch folder, or one of a different sweep, is refused
  with a message saying what to do.  The engine writes only the names of
  the layout below and cleans only its own temporary folder.
* **One batch per folder**: an exclusive lock (``fcntl.flock`` on
  ``.sbw-batch/lock``) is held for the whole batch; a second batch into the
  same folder is refused naming the holder's PID.
* **Deterministic**: a run's result depends only on its row of the sweep
  (its scenario and seed); the final tables are assembled in sweep order, so
  1 or N workers and the local or Ray engine give identical tables.  Wall
  times and attempt counts, which are not reproducible, go to ``runs.csv``
  only.
* **Resumable, checked**: each finished run leaves ``runs/<run_id>.json``
  (written last, after its segment table and history) with the SHA-256,
  size and row count of both files; a rerun skips a run only when its
  record is sound and its files match it, and reruns the others (a damaged
  record or file is rerun, never fatal).
* **Atomic**: every file is written under a temporary name in
  ``.sbw-batch/tmp/``, flushed to disk and renamed (``os.replace``): never a
  truncated file.
* **Fault tolerant**: a run that raises is retried up to ``max_attempts``
  times (bad input found only at run time, ``ParameterError`` or
  ``ConfigFileError``, is recorded at once), then recorded as failed with
  its error; a crashed worker process (segfault, SIGKILL) breaks the pool:
  the runs in flight rerun one at a time in a new pool, and only the one
  that crashes again alone is charged an attempt.
* **Workers start at once**: on Linux the pool workers are forked from a
  fork server that has imported what the runs need, instead of each
  importing it (:func:`start_method`); elsewhere they are spawned.  A
  worker never inherits the batch process's own state: results are the
  same either way.
* **Workers die with the batch**: each pool worker (named
  :data:`WORKER_NAME`) asks the kernel for SIGKILL when its parent (the
  fork server, or the batch process) dies (``PR_SET_PDEATHSIG``) and
  watches the batch process too; the fork server ends with the batch
  process.  SIGINT and SIGTERM stop the workers, remove the temporary
  files and raise :class:`~sbw_eval.errors.Interrupted` (how many runs
  are done; rerunning the same command resumes).

The engine's parts (docs/batch-engine.md, "Inside the engine"):
:mod:`~sbw_eval.batch.files` (atomic writes), :mod:`~sbw_eval.batch.records`
(run records), :mod:`~sbw_eval.batch.task` (one run, in a worker),
:mod:`~sbw_eval.batch.scheduler` (retries and crash reruns, both engines),
:mod:`~sbw_eval.batch.pool` (the local engine), :mod:`~sbw_eval.batch.ray_engine`,
:mod:`~sbw_eval.batch.compiled` (numba's cache and warm-up),
:mod:`~sbw_eval.batch.assemble` (table assembly), :mod:`~sbw_eval.batch.folder`
(the output folder and its lock); this module orchestrates them.

Layout of the output folder::

    sweep.json            the expanded runs (parameters and resolved scenarios)
    runs/<run_id>.json    per-run status, episode row, attempts, wall time, file checksums
    runs/<run_id>.segments.parquet
    histories/<run_id>.parquet   decimated time history (100 Hz)
    segments.parquet / .csv      all per-segment rows, sweep order
    episodes.parquet / .csv      one row per run, failed runs included
    runs.csv              bookkeeping: attempts and wall time per run
    passivity_gamma.parquet / .csv   passivity margins and effective damping over γ
    gamma_choice.parquet / .csv      the γ the update (6.5, 6.6) picks, per case
    passivity_setup.json  the plant, sensor, bounds and model those two were computed for
    controllers.json      per controller: its declared name, whether it renders the model
    axis_overrides.json   the sweep axes the command line replaced (batch --surfaces …)
    .sbw-batch/lock       the batch lock (holds the PID of the running batch)
    .sbw-batch/tables.json   SHA-256, size and rows of the tables (checked by the report)
    .sbw-batch/manifest.json provenance: code, libraries, CPU, BLAS (docs/provenance.md)
    .sbw-batch/tmp/       temporary files while they are written
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from sbw_eval.batch import provenance
from sbw_eval.batch.assemble import assemble
from sbw_eval.batch.compiled import (
    COMPILED_SOURCE_DIRS,
    PRELOAD_MODULES,
    compile_before_fan_out,
    compiled_sources_digest,
    refresh_numba_cache,
)
from sbw_eval.batch.files import atomic_write, remove_temporary, temporary_files, write_json
from sbw_eval.batch.folder import (
    LEFTOVER_WORKER_WAIT_S,
    batch_lock,
    check_output_folder,
    writable_folder,
)
from sbw_eval.batch.layout import tmp_dir_of
from sbw_eval.batch.pool import (
    WATCHDOG_PERIOD_S,
    WORKER_NAME,
    descendants,
    pool_workers,
    run_local,
    start_method,
)
from sbw_eval.batch.ray_engine import ClusterGone
from sbw_eval.batch.records import RUN_FILES, done, read_record, verify_run_files
from sbw_eval.batch.scheduler import DETERMINISTIC_ERRORS, RetryScheduler
from sbw_eval.batch.task import execute_run
from sbw_eval.errors import ClusterLost, Interrupted, ParameterError
from sbw_eval.validation import positive_int
from scenarios.sweep import Run, load_sweep

__all__ = [
    "COMPILED_SOURCE_DIRS", "DETERMINISTIC_ERRORS", "ENGINES", "LEFTOVER_WORKER_WAIT_S",
    "PRELOAD_MODULES", "RUN_FILES", "WATCHDOG_PERIOD_S", "WORKER_NAME", "BatchSummary",
    "RetryScheduler", "atomic_write", "batch_lock", "check_output_folder",
    "compile_before_fan_out", "compiled_sources_digest", "descendants", "execute_run",
    "pool_workers", "read_record", "refresh_numba_cache", "run_batch", "start_method",
    "temporary_files", "verify_run_files",
]  # fmt: skip
"""The engine's public names, from the modules that hold them (importable from here)."""

ENGINES = ("local", "ray")
"""Batch engines: a local process pool, or Ray (local by default, or a cluster)."""


@dataclass(frozen=True)
class BatchSummary:
    """What a batch did.

    Attributes
    ----------
    out_dir
        Output folder.
    total, ran, skipped, failed
        Runs in the sweep, runs executed now, runs already done, runs failed.
    provenance
        The batch manifest's ``provenance`` (this process's) and ``provenances``
        (every one its runs came from), :mod:`sbw_eval.batch.provenance`.
    """

    out_dir: Path
    total: int
    ran: int
    skipped: int
    failed: int
    provenance: dict[str, Any] | None = None


class _Stop(Exception):
    """SIGTERM (or SIGINT) received by the batch."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signum)


@contextlib.contextmanager
def _signals_raise() -> Iterator[None]:
    """Turn SIGINT and SIGTERM into :class:`_Stop` while the batch runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal must not cut the clean-up
            signal.signal(sig, signal.SIG_IGN)
        raise _Stop(signum)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def run_batch(
    sweep_path: str | Path,
    out_dir: str | Path,
    *,
    workers: int = 1,
    engine: str = "local",
    max_attempts: int = 2,
    ray_address: str | None = None,
    progress: bool = False,
    allow_mixed_provenance: bool = False,
    overrides: dict[str, list[Any]] | None = None,
) -> BatchSummary:
    """Run (or resume) a sweep into ``out_dir``.

    Parameters
    ----------
    sweep_path
        Sweep TOML file (:mod:`scenarios.sweep`).
    out_dir
        Output folder: new, empty, or a batch folder of the same sweep (resumed).
    workers
        Worker processes of the local engine, 1 … 64.
    engine
        ``"local"`` or ``"ray"``.
    max_attempts
        Attempts per run before it is recorded as failed, 1 … 10.
    ray_address
        Ray cluster address (``None``: a local Ray instance).
    progress
        Show a progress bar (rich) on stderr.
    allow_mixed_provenance
        Resume a folder begun with another provenance (code, libraries, CPU,
        BLAS); each run record names the provenance it came from.
    overrides
        Sweep axes replaced from the command line (``{"surfaces": [...], ...}``,
        :func:`scenarios.sweep.load_sweep`); written to ``axis_overrides.json``,
        listed in the table manifest.

    Raises
    ------
    ParameterError, ConfigFileError
        Bad options, sweep or scenario, or an output folder the batch does
        not own or cannot write, or one another batch is running into.
    Interrupted
        SIGINT or SIGTERM: the workers are stopped, no temporary file is
        left, and rerunning the same command resumes.
    ClusterLost
        The Ray engine lost the cluster given by ``ray_address`` (or its own
        cluster twice): the same, with exit status 3.
    """
    if engine not in ENGINES:
        raise ParameterError("engine", f"must be one of {list(ENGINES)}, got {engine!r}")
    workers = positive_int("workers", workers, 1, 64)
    max_attempts = positive_int("max_attempts", max_attempts, 1, 10)
    _, runs = load_sweep(sweep_path, overrides)  # validated before anything is written
    if engine == "ray" and ray_address is not None:
        from sbw_eval.batch.ray_engine import check_address

        check_address(ray_address)
    out = Path(out_dir)
    check_output_folder(out, runs)
    writable_folder(out)
    recorded = 0
    skipped = 0
    try:
        with _signals_raise(), batch_lock(out):
            check_output_folder(out, runs)  # again, under the lock
            tmp = tmp_dir_of(out)
            manifest = provenance.begin(
                out, allow_mixed_provenance, lambda path, data: write_json(path, data, tmp)
            )  # a resume with another provenance is refused here, before anything is written
            for sub in ("runs", "histories"):
                (out / sub).mkdir(exist_ok=True)
            write_json(
                out / "sweep.json",
                [{**r.row(), "resolved": r.scenario.model_dump(mode="json")} for r in runs],
                tmp,
            )
            todo = [r for r in runs if not done(out, r)]
            skipped = len(runs) - len(todo)

            def count() -> None:
                nonlocal recorded
                recorded += 1

            failed = _dispatch_shown(todo, out, engine, workers, max_attempts, ray_address,
                                     count, progress)  # fmt: skip
            assemble(out, runs, overrides)
            remove_temporary(out)  # a worker killed mid-write leaves its file
    except ClusterGone as gone:  # the Ray engine lost its cluster: stopped like SIGTERM
        remove_temporary(out)
        raise ClusterLost(
            f"{gone.reason}: batch stopped with {skipped + recorded} of {len(runs)} runs done; "
            f"run the same command again to resume ({out})"
        ) from None
    except (_Stop, KeyboardInterrupt) as stop:
        signum = stop.signum if isinstance(stop, _Stop) else int(signal.SIGINT)
        remove_temporary(out)
        name = signal.Signals(signum).name
        raise Interrupted(
            signum,
            f"{name}: batch stopped with {skipped + recorded} of {len(runs)} runs done; "
            f"run the same command again to resume ({out})",
        ) from None
    here = provenance.current_provenance()
    mixed = {"provenances": manifest["provenances"]} if len(manifest["provenances"]) > 1 else {}
    return BatchSummary(out, len(runs), len(todo), skipped, failed, {"provenance": here, **mixed})


def _dispatch_shown(
    todo: list[Run], out: Path, engine: str, workers: int, max_attempts: int,
    ray_address: str | None, count: Callable[[], None], progress: bool,
) -> int:  # fmt: skip
    """:func:`_dispatch`, with a progress bar (rich) on stderr when ``progress``."""
    if not (progress and todo):
        return _dispatch(todo, out, engine, workers, max_attempts, ray_address, count)
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task(f"{len(todo)} runs", total=len(todo))

        def tick() -> None:
            count()
            bar.advance(task)

        return _dispatch(todo, out, engine, workers, max_attempts, ray_address, tick)


def _dispatch(
    todo: list[Run], out: Path, engine: str, workers: int, max_attempts: int,
    ray_address: str | None, tick: Callable[[], None],
) -> int:  # fmt: skip
    if not todo:
        return 0
    if engine == "ray":
        from sbw_eval.batch.ray_engine import run_ray

        return run_ray(todo, out, max_attempts, ray_address, tick)
    return run_local(todo, out, workers, max_attempts, tick)
