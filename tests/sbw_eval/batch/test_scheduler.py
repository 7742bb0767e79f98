"""The retry bookkeeping both engines share: attempts, crash reruns, suspects, records."""

import json
from pathlib import Path

import pytest

from sbw_eval.batch.scheduler import POOL_CRASH_ERROR, RetryScheduler
from sbw_eval.errors import ParameterError
from scenarios.sweep import Run, load_sweep

SMOKE = Path(__file__).resolve().parents[3] / "scenarios" / "sweeps" / "smoke.toml"


@pytest.fixture
def runs() -> list[Run]:
    return load_sweep(SMOKE)[1][:2]


@pytest.fixture
def out(tmp_path: Path) -> Path:
    for sub in ("runs", ".sbw-batch/tmp"):
        (tmp_path / sub).mkdir(parents=True)
    return tmp_path


def _record(out: Path, run: Run) -> dict:
    return json.loads((out / "runs" / f"{run.run_id}.json").read_text())


def _ok(run: Run) -> dict:
    return {"episode": {"run_id": run.run_id, "status": "ok"}, "wall_s": 0.5, "files": {}}


def test_an_error_is_retried_then_recorded(runs, out):
    ticks = []
    sched = RetryScheduler(runs[:1], out, 2, lambda: ticks.append(1))
    for _ in range(2):
        run = sched.next()
        assert run is runs[0] and sched.next() is None  # one run, in flight
        sched.report_error(run, RuntimeError("boom"))
    assert not sched.pending and sched.failed == 1 and ticks == [1]
    rec = _record(out, runs[0])
    assert (rec["attempts"], rec["reruns_after_crash"]) == (2, 0)
    assert rec["episode"]["status"] == "failed" and rec["episode"]["error"] == "RuntimeError: boom"


def test_bad_input_found_at_run_time_is_recorded_at_once(runs, out):
    sched = RetryScheduler(runs[:1], out, 5, lambda: None)
    sched.report_error(sched.next(), ParameterError("gain", "must be > 0"))
    assert not sched.pending and sched.failed == 1 and _record(out, runs[0])["attempts"] == 1


def test_pool_crash_suspects_run_alone_and_the_culprit_is_charged(runs, out):
    a, b = runs
    sched = RetryScheduler(runs, out, 2, lambda: None)
    assert [sched.next(2), sched.next(2), sched.next(2)] == [a, b, None]
    sched.report_pool_crash([a, b])  # which one crashed it is not known: neither charged
    assert sched.attempts == {a.run_id: 0, b.run_id: 0} and sched.suspects == {a.run_id, b.run_id}
    assert sched.queue == [b, a]  # each back at the front, as the pool's futures came
    assert sched.next(2) == b and sched.next(2) is None  # a suspect runs alone
    sched.report_ok(b, _ok(b))
    assert (_record(out, b)["attempts"], _record(out, b)["reruns_after_crash"]) == (1, 1)
    assert sched.next(2) == a and sched.next(2) is None
    sched.report_pool_crash([a])  # a suspect alone: the culprit, charged, rerun while attempts left
    assert sched.attempts[a.run_id] == 1 and sched.next(2) == a
    sched.report_pool_crash([a])
    rec = _record(out, a)
    assert (rec["attempts"], rec["reruns_after_crash"]) == (2, 3)
    assert rec["episode"]["error"] == POOL_CRASH_ERROR and sched.failed == 1


def test_one_run_in_flight_when_an_idle_worker_dies_is_not_charged(runs, out):
    # a pool breaks when any worker dies: with one run in flight and its neighbour idle (killed
    # from outside), that run is a suspect first, not the culprit; the batch's one attempt is kept
    a, b = runs
    sched = RetryScheduler(runs, out, 1, lambda: None)
    assert sched.next(2) == a
    sched.report_ok(a, _ok(a))
    assert sched.next(2) == b
    sched.report_pool_crash([b])
    assert sched.attempts[b.run_id] == 0 and sched.suspects == {b.run_id} and sched.failed == 0
    assert sched.next(2) == b and sched.next(2) is None  # alone now
    sched.report_ok(b, _ok(b))
    assert (_record(out, b)["attempts"], _record(out, b)["reruns_after_crash"]) == (1, 1)
    # a suspect that crashes the pool it ran alone in, on its last attempt, is recorded as failed
    for sub in ("runs", ".sbw-batch/tmp"):
        (out / "c" / sub).mkdir(parents=True)
    c = RetryScheduler(runs[:1], out / "c", 1, lambda: None)
    c.report_pool_crash([c.next()])
    c.report_pool_crash([c.next()])
    rec = _record(out / "c", a)
    assert (rec["attempts"], rec["reruns_after_crash"], c.failed) == (1, 2, 1)


def test_a_dead_worker_is_rerun_uncharged_until_its_limit(runs, out):
    sched = RetryScheduler(runs[:1], out, 2, lambda: None)
    sched.report_crash(sched.next(), "its Ray worker or node died (WorkerCrashedError)", 1)
    assert sched.pending and sched.attempts[runs[0].run_id] == 0
    sched.report_crash(sched.next(), "its Ray worker or node died (WorkerCrashedError)", 1)
    rec = _record(out, runs[0])
    assert (rec["attempts"], rec["reruns_after_crash"]) == (0, 2)
    assert rec["episode"]["error"].endswith("on every one of 2 tries")


def test_a_try_given_back_is_not_charged(runs, out):
    a, b = runs
    sched = RetryScheduler(runs, out, 2, lambda: None)
    first, second = sched.next(), sched.next()
    sched.give_back(second)  # not submitted
    sched.give_back(first, crashed=True)  # lost with its cluster
    assert sched.queue == [a, b] and sched.attempts == {a.run_id: 0, b.run_id: 0}
    assert sched.reruns == {a.run_id: 1, b.run_id: 0} and not sched.running
