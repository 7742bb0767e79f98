"""Fixtures shared by test files of more than one folder (paths and helpers: ``tests/support.py``).

A fixture used by one file stays in that file; one used by the files of one
folder goes into that folder's ``conftest.py``; this file holds the rest.
"""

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
