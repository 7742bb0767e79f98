"""The Ray engine of ``sbw-eval batch`` (``--engine ray``): the batch's runs as Ray tasks.

The tasks are :func:`sbw_eval.batch.task.execute_run`, the same function
the local engine's pool workers call, and the retries and crash reruns are
counted by the same :class:`~sbw_eval.batch.scheduler.RetryScheduler`, so
both engines write the same files and the run records stay the single
account of what ran.

Guarantees:

* **Loopback only**: the cluster the engine starts for itself (no
  ``--ray-address``) has one node on ``127.0.0.1``: the GCS, the raylet,
  the agents, every worker and the batch process's own Ray server listen
  on the loopback interface only, and no dashboard is started.  Ray turns
  a node address of ``127.0.0.1`` into the machine's outward address
  (``services.resolve_ip_for_localhost``) unless its multi-node support is
  off (``ray_constants.ENABLE_RAY_CLUSTER``); the engine turns it off
  around ``ray.init`` of its own cluster only (:func:`start_local_cluster`).
  A cluster given by ``--ray-address`` is the user's explicit choice.
* **A run's own error or a dead worker**: an exception raised by a run is
  retried up to ``max_attempts`` (bad input found at run time,
  ``ParameterError`` / ``ConfigFileError``, is recorded at once), each try
  counted in ``attempts``.  A task whose worker process or node died
  (``WorkerCrashedError``, ``NodeDiedError``, ``ObjectLostError``) is not the
  run's fault: it is submitted again, on whatever nodes remain, without
  charging an attempt, and counted in ``reruns_after_crash``; a run that
  loses its worker :data:`CRASH_RERUNS` times more is recorded as failed.
  Ray's own task retries are off (``max_retries=0``,
  ``retry_exceptions=False``): they rerun a task without telling the
  caller, so the run records would say one attempt for a run that ran
  three times.
* **The engine's own cluster dies** (its GCS, raylet or an agent killed —
  a killed agent takes its raylet with it): the engine watches those
  processes every :data:`POLL_S` and the errors the tasks end with; the
  cluster is then shut down, started again once, and the runs not yet
  recorded go on in it (not charged).  A second loss stops the batch.
* **The client loses a cluster given by ``--ray-address``** (its GCS no
  longer answers, or the raylet the batch process is attached to died):
  the batch stops at once with one line saying how many runs are done
  and that rerunning the same command resumes
  (:class:`~sbw_eval.errors.ClusterLost`, exit status 3), like SIGTERM.
* **Nothing outlives the batch**: the engine's own cluster is shut down at
  the end; a reaper in its own session kills its processes should the batch
  process be SIGKILLed (:func:`start_ray_reaper`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from sbw_eval.batch.pool import descendants
from sbw_eval.batch.scheduler import RetryScheduler, error_text
from sbw_eval.batch.task import execute_run, payload
from scenarios.sweep import Run

POLL_S = 0.5
"""How often the engine looks at its cluster while it waits for results [s]."""

CRASH_RERUNS = 3
"""Times a run is submitted again after its worker or node died before it is recorded as failed."""

CLUSTER_RESTARTS = 1
"""Times the engine starts its own local cluster again after it died."""

GCS_PROBE_TIMEOUT_S = 2.0
"""Longest wait for the GCS of a cluster given by ``--ray-address`` to accept a connection [s]."""

SYSTEM_PROCESS_NAMES = ("gcs_server", "raylet")
"""``/proc/<pid>/comm`` of the cluster's daemons the engine watches (with every ``…Agent``)."""

LOOPBACK = "127.0.0.1"
"""The only address the engine's own cluster listens on."""


class ClusterGone(Exception):
    """The Ray cluster of the batch is lost (raised inside the engine only).

    Parameters
    ----------
    reason
        What was seen (a process gone, a connection refused, a task's error).
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


@contextlib.contextmanager
def _loopback_node_address() -> Iterator[None]:
    """Let ``ray.init`` keep ``127.0.0.1`` as the node address (see the module docstring)."""
    import ray._private.ray_constants as ray_constants

    before = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = before


def start_local_cluster() -> None:
    """Start the engine's own one-node Ray cluster on the loopback interface, without dashboard."""
    import ray

    with _loopback_node_address():
        ray.init(
            address="local",  # never attach to a cluster found on the machine
            _node_ip_address=LOOPBACK,
            include_dashboard=False,
            log_to_driver=False,
        )


def _comm(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def system_processes(pid: int | None = None) -> dict[int, str]:
    """The Ray daemons (GCS, raylet, agents) under process ``pid`` (default: this one), by PID."""
    found = {}
    for child in descendants(os.getpid() if pid is None else pid):
        name = _comm(child)
        if name in SYSTEM_PROCESS_NAMES or name.endswith("Agent"):
            found[child] = name
    return found


def start_ray_reaper() -> None:
    """Make the local Ray cluster this process started die with it.

    Ray's daemons (GCS, raylet and their agents) are children of the batch
    process; its workers die with the raylet, but after a SIGKILL of the batch
    the dashboard and runtime-env agents lived on.  A small process in its own
    session waits for the batch process and kills the cluster's processes
    then; after a normal ``ray.shutdown()`` it finds them gone.
    """
    pids = [str(p) for p in descendants(os.getpid())]
    if not pids:
        return
    subprocess.Popen(
        [sys.executable, "-m", "sbw_eval.batch.reaper", str(os.getpid()), *pids],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip


def _gcs_answers(address: str) -> bool:
    """Whether the GCS at ``host:port`` accepts a TCP connection."""
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), GCS_PROBE_TIMEOUT_S):
            return True
    except (OSError, ValueError):
        return False


@contextlib.contextmanager
def _keep_signal_handlers() -> Iterator[None]:
    """Put back the SIGINT / SIGTERM handlers ``ray.init`` replaces.

    ``ray.init`` makes SIGTERM ``sys.exit(15)``: a SIGTERMed Ray batch then
    ended with status 15, a traceback and its temporary files, instead of
    the batch's own one line, status 143 and a clean folder.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            if handler is not None:
                signal.signal(sig, handler)


def check_address(address: str) -> None:
    """Refuse a ``--ray-address`` at which no GCS answers (``ray.init`` would wait without end).

    Raises
    ------
    ParameterError
        Nothing accepts a connection at ``address`` (``host:port``).
    """
    if not _gcs_answers(address):
        from sbw_eval.errors import ParameterError

        raise ParameterError(
            "ray_address", f"no Ray cluster answers at {address}; give host:port of a running "
            "cluster's GCS, or leave it out for a local cluster of the batch's own"
        )  # fmt: skip


class _Watch:
    """Says whether the batch's cluster is still there (``None``) or why it is not."""

    def __init__(self, own: bool) -> None:
        import ray

        self.own = own
        self.gcs = ray.get_runtime_context().gcs_address
        self.daemons = system_processes() if own else {}

    def lost(self) -> str | None:
        for pid, name in self.daemons.items():
            if _comm(pid) != name:
                return f"its {name} process (PID {pid}) is gone"
        if not _gcs_answers(self.gcs):
            return f"its GCS at {self.gcs} does not answer"
        return None


def run_ray(
    runs: list[Run], out_dir: Path, max_attempts: int, address: str | None,
    tick: Callable[[], None],
) -> int:  # fmt: skip
    """Run ``runs`` as Ray tasks and record each; returns the number of failed runs.

    Parameters
    ----------
    runs
        The runs still to do, in sweep order.
    out_dir
        The batch folder.
    max_attempts
        Tries of a run that raises before it is recorded as failed.
    address
        A cluster to attach to (``--ray-address``), or ``None``: the engine's
        own local cluster.
    tick
        Called once per recorded run.

    Raises
    ------
    ClusterGone
        The cluster given by ``address`` was lost, or the engine's own
        cluster died again after its restart; the runs recorded so far stay
        recorded.
    """
    with contextlib.redirect_stdout(sys.stderr):  # Ray prints a daemon's death to stdout
        return _run_tasks(runs, out_dir, max_attempts, address, tick)


def _run_tasks(
    runs: list[Run], out_dir: Path, max_attempts: int, address: str | None,
    tick: Callable[[], None],
) -> int:  # fmt: skip
    """:func:`run_ray` with the batch process's stdout kept for its own output."""
    import ray

    own = address is None
    sched = RetryScheduler(runs, out_dir, max_attempts, tick)
    order = {r.run_id: i for i, r in enumerate(runs)}
    restarts = 0
    while sched.pending:
        started = not ray.is_initialized()
        restartable = own and started
        if started:
            _connect(address)
        in_flight: dict[Any, Run] = {}
        try:
            _drain(sched, out_dir, in_flight, _Watch(restartable))
        except ClusterGone as gone:
            for run in sorted(in_flight.values(), key=lambda r: order[r.run_id], reverse=True):
                sched.give_back(run, crashed=True)  # the cluster's fault, not the run's
            if not restartable or restarts >= CLUSTER_RESTARTS:
                where = f"at {address}" if address else "started by the batch"
                raise ClusterGone(f"the Ray cluster {where} was lost: {gone.reason}") from None
            restarts += 1
        finally:
            if started:
                with contextlib.suppress(Exception):
                    ray.shutdown()
    return sched.failed


def _connect(address: str | None) -> None:
    """Start the engine's own cluster (``address`` ``None``) or attach to the one at ``address``."""
    import ray

    with _keep_signal_handlers():
        if address is None:
            start_local_cluster()
            start_ray_reaper()
        else:
            check_address(address)
            ray.init(address=address, include_dashboard=False, log_to_driver=False)


def _drain(sched: RetryScheduler, out_dir: Path, in_flight: dict[Any, Run], watch: _Watch) -> None:
    """Submit every run the scheduler holds and report each task's end, until none is left.

    Raises
    ------
    ClusterGone
        The cluster is lost; ``in_flight`` holds the runs it took with it.
    """
    import ray

    looked = time.monotonic()
    remote = ray.remote(max_retries=0, retry_exceptions=False)(execute_run)
    while sched.pending or in_flight:
        while (run := sched.next()) is not None:
            try:
                in_flight[remote.remote(payload(run, out_dir))] = run
            except ray.exceptions.RayError as err:
                sched.give_back(run)
                raise ClusterGone(f"a task could not be submitted ({error_text(err)})") from None
        try:
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=POLL_S)
        except ray.exceptions.RayError as err:
            raise ClusterGone(error_text(err)) from None
        if not ready or time.monotonic() - looked > POLL_S:
            looked = time.monotonic()
            why = watch.lost()
            if why is not None:
                raise ClusterGone(why)
        if ready:
            _report(sched, ready[0], in_flight, watch)


def _report(sched: RetryScheduler, ref: Any, in_flight: dict[Any, Run], watch: _Watch) -> None:
    """Tell the scheduler how the task ``ref`` ended (its run leaves ``in_flight``)."""
    import ray

    system_errors = (
        ray.exceptions.WorkerCrashedError,
        ray.exceptions.NodeDiedError,
        ray.exceptions.ObjectLostError,
    )
    cluster_errors = (ray.exceptions.LocalRayletDiedError, ray.exceptions.RaySystemError)
    run = in_flight.pop(ref)
    try:
        res = ray.get(ref)
    except cluster_errors as err:
        in_flight[ref] = run
        raise ClusterGone(error_text(err)) from None
    except system_errors as err:
        why = watch.lost()
        if why is not None:  # the whole cluster, not this run's worker
            in_flight[ref] = run
            raise ClusterGone(why) from None
        sched.report_crash(run, f"its Ray worker or node died ({type(err).__name__})", CRASH_RERUNS)
    except ray.exceptions.RayTaskError as err:  # the run's own exception
        sched.report_error(run, err.cause if err.cause is not None else err)
    else:
        sched.report_ok(run, res)
