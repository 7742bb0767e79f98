"""Fixtures shared by test files of more than one folder (paths and helpers: ``tests/support.py``).

A fixture used by one file stays in that file; one used by the files of one
folder goes into that folder's ``conftest.py``; this file holds the rest.

It also holds the one hook of the parallel run (``pytest -n N``, pytest-xdist,
as ``make test-fast`` runs): :func:`pytest_runtestloop` compiles numba's shared
code once, in the controller, before any test is handed to a worker.
"""

from collections.abc import Generator
from pathlib import Path

import pytest

from sbw_eval.batch.engine import run_batch
from tests.support import SMOKE_SWEEP


@pytest.fixture(scope="session")
def smoke_one_worker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke sweep's batch folder, run once per session by the local engine with 1 worker.

    Tests compare other engines, worker counts and resumes against it; a test
    that changes a batch folder copies this one first.
    """
    out = tmp_path_factory.mktemp("smoke1")
    summary = run_batch(SMOKE_SWEEP, out, workers=1)
    assert summary.total >= 8 and summary.failed == 0
    return out


@pytest.hookimpl(wrapper=True)
def pytest_runtestloop(session: pytest.Session) -> Generator[None, object, object]:
    """In a parallel run's controller, compile the code every env test needs before the tests.

    With ``-n N`` (pytest-xdist) each worker is a fresh process.  On a cold
    numba cache (a fresh clone) every worker would compile the serial kernel
    and the env glue itself, at the same time (about 35 s of CPU each).  The
    controller, which collects no tests, is started and has launched its
    workers when this runs: it compiles that code once
    (:func:`sbw_eval.batch.compiled.compile_before_fan_out`, the same warm-up
    the batch engine runs before its workers) while the workers collect, and
    only then hands out tests, which load the code from the disk cache.  With
    a warm cache this costs the controller the load (about 2 s, hidden behind
    the workers' collection).  A serial run (no ``-n``) and the workers
    themselves skip it; should the warm-up fail, the tests compile what they
    need, and report what fails, as in a serial run.
    """
    parallel = getattr(session.config.option, "numprocesses", None)
    if parallel and not hasattr(session.config, "workerinput"):
        from sbw_eval.batch.compiled import compile_before_fan_out

        try:
            compile_before_fan_out()
        except Exception as exc:  # the tests that need the code compile it and say why
            reporter = session.config.pluginmanager.get_plugin("terminalreporter")
            if reporter is not None:
                reporter.write_line(f"warm-up before the workers failed: {exc!r}")
    return (yield)
