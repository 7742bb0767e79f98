"""A finished batch's exit status and the one line that says how it went.

``sbw-eval batch`` exits with :data:`EXIT_OK` only when every run of the
sweep is ok (run now or skipped as already done), with
:data:`EXIT_RUNS_FAILED` when the batch finished but some runs failed (the
tables, the report inputs and the failure records are written all the
same), with 2 on bad input, :data:`EXIT_CLUSTER_LOST` when the Ray cluster
given by ``--ray-address`` was lost, and 130 / 143 on SIGINT / SIGTERM.
A script can trust the status without reading a table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

EXIT_OK = 0
"""Every planned run of the sweep is ok."""

EXIT_RUNS_FAILED = 1
"""The batch finished, but some runs failed (their errors are in the tables and records)."""

EXIT_CLUSTER_LOST = 3
"""The batch stopped because its Ray cluster was lost; rerunning the command resumes."""

ERROR_SHOWN_CHARS = 160
"""Longest excerpt of the first failed run's error in the summary line [characters]."""


def failed_runs(out_dir: Path) -> list[tuple[str, str]]:
    """``(run_id, error)`` of every failed run of a finished batch folder, in sweep order."""
    import pyarrow.parquet as pq

    table = pq.read_table(out_dir / "episodes.parquet", columns=["run_id", "status", "error"])
    rows = table.to_pydict()
    return [
        (run_id, str(error))
        for run_id, status, error in zip(rows["run_id"], rows["status"], rows["error"], strict=True)
        if status == "failed"
    ]


def batch_outcome(summary: Any) -> tuple[str, int, dict[str, Any]]:
    """The summary line, exit status and counts of a finished batch.

    Parameters
    ----------
    summary
        The :class:`~sbw_eval.batch.engine.BatchSummary` of the batch.

    Returns
    -------
    line
        One line: how many runs are ok, how many failed and where the
        reasons are (the ``error`` column of ``episodes.csv`` and the run
        records), with the first failed run's error.
    status
        :data:`EXIT_OK` or :data:`EXIT_RUNS_FAILED`.
    counts
        ``ok`` and ``failed`` runs of the whole sweep, ``failed_run_ids``
        and ``reasons`` (where the errors are written), for ``--json``.
    """
    out = Path(summary.out_dir)
    failed = failed_runs(out) if summary.failed else []
    ok = summary.total - len(failed)
    counts: dict[str, Any] = {
        "ok": ok,
        "failed_run_ids": [run_id for run_id, _ in failed],
        "reasons": str(out / "episodes.csv") if failed else "",
    }
    done = f"ran {summary.ran}, skipped {summary.skipped} already done"
    if not failed:
        return f"batch: all {summary.total} runs ok ({done}) in {out}", EXIT_OK, counts
    first_id, first_error = failed[0]
    if len(first_error) > ERROR_SHOWN_CHARS:
        first_error = first_error[: ERROR_SHOWN_CHARS - 1] + "…"
    line = (
        f"batch: {len(failed)} of {summary.total} runs failed ({done}); reasons in the "
        f"error column of {out / 'episodes.csv'} and in {out / 'runs'}/<run_id>.json; "
        f"first: {first_id}: {first_error}"
    )
    return line, EXIT_RUNS_FAILED, counts
