"""The local engine: a process pool of workers that die with the batch, fed by the scheduler.

Each pool worker (named :data:`WORKER_NAME`) is forked from a fork server
that has imported what the runs need (:func:`start_method`), asks the kernel
for SIGKILL when its parent dies (``PR_SET_PDEATHSIG``) and watches the
batch process too, and holds ``.sbw-batch/workers.lock`` shared until it
exits, so that a later batch into the folder waits for it.
:func:`run_local` feeds the pool from a
:class:`~sbw_eval.batch.scheduler.RetryScheduler`; a run past its hard limit
has its worker (and the pool) stopped, and a crashed worker breaks the pool:
a new pool takes the runs that are left.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.context import BaseContext
from pathlib import Path
from typing import Any

from sbw_eval.batch.compiled import PRELOAD_MODULES, compile_before_fan_out, refresh_numba_cache
from sbw_eval.batch.layout import STATE_DIR
from sbw_eval.batch.runner import hard_limit_s
from sbw_eval.batch.scheduler import RetryScheduler
from sbw_eval.batch.task import execute_run, payload
from scenarios.sweep import Run

WATCHDOG_PERIOD_S = 0.2
"""How often a pool worker checks that its parent is alive [s]."""

WORKER_NAME = "sbw-batch-work"
"""Process name (``/proc/<pid>/comm``, 15 bytes at most) of a local engine's pool worker."""

_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15


def _prctl(option: int, arg: int | bytes) -> None:
    """``prctl(2)`` on Linux (a no-op elsewhere or where libc cannot be loaded)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(option, arg, 0, 0, 0)


def _die_with_batch(batch_pid: int) -> None:
    """End this process when the batch process ``batch_pid`` ends.

    A worker is a child of the fork server (:func:`start_method`) or, spawned,
    of the batch process itself.  It asks the kernel for SIGKILL when its
    parent dies (``PR_SET_PDEATHSIG``: the fork server ends as soon as the
    batch process does), and a watchdog thread looks at the batch process
    itself (gone, or a zombie) and at the parent.
    """
    from sbw_eval.batch.reaper import gone

    parent = os.getppid()
    _prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != parent or gone(batch_pid):  # died before the request took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCHDOG_PERIOD_S)
            if os.getppid() != parent or gone(batch_pid):
                os._exit(1)

    threading.Thread(target=watch, name="batch-watchdog", daemon=True).start()


_WORKER_LOCK: list[int] = []
"""The worker's open descriptor of ``.sbw-batch/workers.lock`` (held until it exits)."""


def _worker_init(batch_pid: int, workers_lock: str) -> None:
    """Pool worker set-up: die with the batch, leave SIGINT to it, hold the workers' lock."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the batch process stops the workers itself
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_batch(batch_pid)
    _prctl(_PR_SET_NAME, WORKER_NAME.encode())
    fd = os.open(workers_lock, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_SH)  # a later batch waits until every worker of this one is gone
    _WORKER_LOCK.append(fd)


def pool_workers(pid: int) -> list[int]:
    """Process ids of the local engine's pool workers of the batch process ``pid`` (``/proc``)."""
    kids = []
    for child in descendants(pid):
        with contextlib.suppress(OSError):
            if Path(f"/proc/{child}/comm").read_text().strip() == WORKER_NAME:
                kids.append(child)
    return kids


def start_method() -> str:
    """How the local engine starts its workers: ``"forkserver"`` (Linux), else ``"spawn"``.

    The fork server is a fresh interpreter, started by the first batch of a
    process and kept for the later ones, that imports what the runs need
    (:data:`PRELOAD_MODULES`) and forks each worker from itself: a worker
    starts its first run at once instead of importing (about 1.5 s of CPU).
    Unlike a worker forked from the batch process, it inherits neither that
    process's threads (a lock one of them holds would stay held) nor module
    state the process changed (highway-env's intersection scenario sets its
    traffic model's parameters on the class, for one), so every worker
    starts from the same state whatever ran before.  The server ends when
    the process that started it does (it reads a pipe only that process
    holds open), its workers then at once (``PR_SET_PDEATHSIG``).
    """
    if sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods():
        return "forkserver"
    return "spawn"


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Kill the pool's worker processes and wait until they are gone."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        with contextlib.suppress(OSError, ValueError):
            proc.kill()
    for proc in procs:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            proc.join(timeout=5.0)
    pool.shutdown(wait=False, cancel_futures=True)


def descendants(pid: int) -> list[int]:
    """Process ids of every descendant of ``pid`` (from ``/proc``; empty where unreadable)."""
    children: dict[int, list[int]] = {}
    proc = Path("/proc")
    if not proc.is_dir():
        return []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out: list[int] = []
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _context(workers: int, n_runs: int) -> BaseContext:
    """The multiprocessing context of the pool, its compiled code ready (or being made ready)."""
    refresh_numba_cache()
    method = start_method()
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":  # the server compiles (or loads) the code for its workers
        ctx.set_forkserver_preload(list(PRELOAD_MODULES))  # read when the server starts
    elif workers > 1 and n_runs > 1:
        compile_before_fan_out()  # spawned workers load it instead of all compiling it at once
    return ctx


def run_local(
    runs: list[Run], out_dir: Path, workers: int, max_attempts: int, tick: Callable[[], None]
) -> int:
    """Process-pool engine; returns the number of failed runs.

    A crashed worker breaks the whole pool, and the pool does not say which
    run it was carrying: the scheduler's suspects
    (:meth:`~sbw_eval.batch.scheduler.RetryScheduler.report_pool_crash`) then
    rerun one at a time in the next pool.
    """
    ctx = _context(workers, len(runs))
    sched = RetryScheduler(runs, out_dir, max_attempts, tick)
    init_args = (os.getpid(), str(out_dir / STATE_DIR / "workers.lock"))
    while sched.pending:
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=init_args
        )
        try:
            broken = _feed(pool, sched, out_dir, workers)
        except BaseException:  # interrupted (signal) or the engine failed: no worker outlives it
            _stop_pool(pool)
            raise
        pool.shutdown(wait=not broken, cancel_futures=True)
    return sched.failed


_Flight = dict[Future[dict[str, Any]], Run]


def _feed(pool: ProcessPoolExecutor, sched: RetryScheduler, out_dir: Path, workers: int) -> bool:
    """Run the scheduler's runs on ``pool`` until none is left or the pool breaks (``True``)."""
    in_flight: _Flight = {}
    deadline: dict[Future[dict[str, Any]], float] = {}  # a hung run's worker is killed
    while sched.pending or in_flight:
        broken = not _submit(pool, sched, out_dir, workers, in_flight, deadline)
        if broken and not in_flight:
            return True
        left_s = min(deadline[f] for f in in_flight) - time.monotonic()
        done, _ = wait(in_flight, timeout=max(left_s, 0.0), return_when=FIRST_COMPLETED)
        if not done and any(time.monotonic() >= deadline[f] for f in in_flight):
            _stop_hung(pool, sched, in_flight, deadline)  # and the others of its pool
            return True
        broken = _collect(done, in_flight, sched) or broken
        if broken:
            sched.report_pool_crash(list(in_flight.values()))
            return True
    return False


def _submit(
    pool: ProcessPoolExecutor, sched: RetryScheduler, out_dir: Path, workers: int,
    in_flight: _Flight, deadline: dict[Future[dict[str, Any]], float],
) -> bool:  # fmt: skip
    """Start the runs the scheduler allows; ``False``: the pool is broken."""
    while (run := sched.next(workers)) is not None:
        try:
            fut = pool.submit(execute_run, payload(run, out_dir))
        except BrokenProcessPool:  # a worker died since the last result came in
            sched.give_back(run)  # not submitted: no attempt
            return False
        in_flight[fut] = run
        deadline[fut] = time.monotonic() + hard_limit_s(run.scenario)
    return True


def _collect(done: set[Future[dict[str, Any]]], in_flight: _Flight, sched: RetryScheduler) -> bool:
    """Report the finished futures to the scheduler; whether one says the pool broke."""
    broken = False
    for fut in done:
        run = in_flight.pop(fut)
        err = fut.exception()
        if err is None:
            sched.report_ok(run, fut.result())
        elif isinstance(err, BrokenProcessPool):
            broken = True
            in_flight[fut] = run  # handled with the others in flight
        else:
            sched.report_error(run, err)
    return broken


def _stop_hung(
    pool: ProcessPoolExecutor, sched: RetryScheduler, in_flight: _Flight,
    deadline: dict[Future[dict[str, Any]], float],
) -> None:  # fmt: skip
    """A run is past its limit and grace: stop the pool; the others go back, uncharged."""
    _stop_pool(pool)
    for fut, run in list(in_flight.items()):
        if time.monotonic() >= deadline[fut]:
            sched.report_timeout(run, hard_limit_s(run.scenario))
        else:  # not the one that hung: back in the queue, no attempt charged
            sched.give_back(run)
    in_flight.clear()
