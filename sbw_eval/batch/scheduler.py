"""The retry bookkeeping of both engines: which run goes next, and what each has cost.

A :class:`RetryScheduler` holds the runs still to do, in sweep order, and per
run its ``attempts`` (tries charged to the run) and ``reruns_after_crash``
(tries lost to a dead worker, a dead node or a lost cluster).  An engine asks
it for the next run (:meth:`RetryScheduler.next`) and reports how each try
ended; the scheduler puts the run back at the front of the queue or records
it (:func:`sbw_eval.batch.records.write_record`), so that the local pool and
the Ray engine count the same way and write the same records.

* a run's own exception is retried up to ``max_attempts`` tries; bad input
  found only at run time (:data:`DETERMINISTIC_ERRORS`) is recorded at once;
* a try that is not the run's fault (the pool was stopped for another run,
  the cluster was lost) is given back: no attempt charged;
* a crashed local pool does not say which run crashed it: the runs in
  flight become *suspects*, are not charged, and each runs alone next; a
  suspect that crashes the pool it runs alone in is charged
  (:meth:`report_pool_crash`);
* a Ray task whose worker or node died is not charged, and is recorded as
  failed after a given number of such reruns (:meth:`report_crash`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from sbw_eval.batch.records import write_record
from sbw_eval.batch.runner import failed_episode, timeout_error
from sbw_eval.errors import ConfigFileError, ParameterError
from scenarios.sweep import Run

DETERMINISTIC_ERRORS = (ConfigFileError, ParameterError)
"""Errors a retry cannot cure (bad input found only at run time): recorded at once."""

POOL_CRASH_ERROR = "worker process crashed (killed or segfault) on every attempt"
"""The error recorded for a suspect that crashed the local pool alone on its last attempt."""


def error_text(err: BaseException) -> str:
    """``"<ExceptionType>: <message>"``: how a run's error is recorded."""
    return f"{type(err).__name__}: {err}"


class RetryScheduler:
    """The runs still to do, their attempts and crash reruns; records each run once it ends.

    Parameters
    ----------
    runs
        The runs to do, in sweep order.
    out_dir
        The batch folder (where the records go).
    max_attempts
        Tries of a run that raises before it is recorded as failed.
    tick
        Called once per recorded run.
    """

    def __init__(
        self, runs: Iterable[Run], out_dir: Path, max_attempts: int, tick: Callable[[], None]
    ) -> None:
        self.queue = list(runs)
        self.attempts = {r.run_id: 0 for r in self.queue}
        self.reruns = {r.run_id: 0 for r in self.queue}
        self.suspects: set[str] = set()
        self.running: dict[str, Run] = {}
        self.failed = 0
        self._out = out_dir
        self._max_attempts = max_attempts
        self._tick = tick

    @property
    def pending(self) -> bool:
        """Whether runs wait in the queue."""
        return bool(self.queue)

    def next(self, limit: int | None = None) -> Run | None:
        """The next run to start, charged one attempt; ``None`` if none may start now.

        None may start when the queue is empty, when ``limit`` runs are
        running, or when a suspect would not run alone.
        """
        if not self.queue or (limit is not None and len(self.running) >= limit):
            return None
        if self.running and (
            self.queue[0].run_id in self.suspects or not self.suspects.isdisjoint(self.running)
        ):
            return None  # a suspect runs alone
        run = self.queue.pop(0)
        self.attempts[run.run_id] += 1
        self.running[run.run_id] = run
        return run

    def _front(self, run: Run) -> None:
        self.running.pop(run.run_id, None)
        self.queue.insert(0, run)

    def give_back(self, run: Run, *, crashed: bool = False) -> None:
        """A try that is not the run's fault (not started, or stopped for another): uncharged.

        ``crashed``: the try was lost with its worker, node or cluster (counted in
        ``reruns_after_crash``).
        """
        self.attempts[run.run_id] -= 1
        self.reruns[run.run_id] += int(crashed)
        self._front(run)

    def report_ok(self, run: Run, result: dict[str, Any]) -> None:
        """The run finished: its record (:func:`~sbw_eval.batch.task.execute_run`'s result)."""
        self.running.pop(run.run_id, None)
        self.suspects.discard(run.run_id)
        rid = run.run_id
        write_record(self._out, run, result["episode"], self.attempts[rid], result["wall_s"],
                     self.reruns[rid], result["files"])  # fmt: skip
        self._tick()

    def report_error(self, run: Run, err: BaseException) -> None:
        """The run raised ``err``: retried while attempts are left, else recorded as failed."""
        retry = self.attempts[run.run_id] < self._max_attempts
        if retry and not isinstance(err, DETERMINISTIC_ERRORS):
            self._front(run)
        else:
            self.fail(run, error_text(err))

    def report_timeout(self, run: Run, limit_s: float) -> None:
        """The run ran past its hard limit ``limit_s`` [s] and was stopped: recorded as failed."""
        self.fail(run, timeout_error(limit_s))

    def report_crash(self, run: Run, why: str, max_reruns: int) -> None:
        """The run's worker or node died (not its fault): rerun, failed after ``max_reruns``."""
        rid = run.run_id
        self.attempts[rid] -= 1
        self.reruns[rid] += 1
        if self.reruns[rid] > max_reruns:
            self.fail(run, f"{why} on every one of {self.reruns[rid]} tries")
        else:
            self._front(run)

    def report_pool_crash(self, runs: list[Run]) -> None:
        """A worker of the local pool crashed while ``runs`` were in flight.

        None is known to be the culprit unless it ran alone as a suspect: a
        pool breaks when any of its workers dies, an idle one included (killed
        from outside, or out of memory), so one run in flight is not yet
        proof.  Each becomes a suspect, uncharged, to run alone.  A suspect
        that crashes the pool it ran alone in is the culprit: charged, and
        rerun alone while attempts are left.
        """
        culprit = len(runs) == 1 and runs[0].run_id in self.suspects
        for run in runs:
            self.reruns[run.run_id] += 1
            if not culprit:
                self.attempts[run.run_id] -= 1
            if not culprit or self.attempts[run.run_id] < self._max_attempts:
                self.suspects.add(run.run_id)
                self._front(run)
            else:
                self.fail(run, POOL_CRASH_ERROR)

    def fail(self, run: Run, error: str) -> None:
        """Record ``run`` as failed with ``error``."""
        self.running.pop(run.run_id, None)
        rid = run.run_id
        write_record(self._out, run, failed_episode(run.row(), error), self.attempts[rid], 0.0,
                     self.reruns[rid])  # fmt: skip
        self.failed += 1
        self._tick()
