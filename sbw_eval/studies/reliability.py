"""``sbw-eval reliability``: the batch survives crashes and gives the same tables.

Runs one sweep three times and compares:

1. **uninterrupted**: the batch as it should run;
2. **worker killed**: a batch in a child process whose pool worker is sent
   SIGKILL once a few runs are done — the pool is rebuilt, the runs the worker
   carried are retried, the batch finishes by itself;
3. **parent killed**: a batch in a child process that is sent SIGKILL itself
   (with its workers) part-way, then resumed in this process.

Figures: runs, failed runs and their errors, the runs retried after the
worker crash, the runs the resume skipped, whether the final tables and the
stored time histories (SHA-256 of their values) are identical, and whether
any temporary file was left behind.  Linux only (child processes are found
through ``/proc``).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.batch.engine import run_batch
from sbw_eval.errors import SimulationError


def history_hashes(out: Path) -> dict[str, str]:
    """SHA-256 of every stored history's values, by run id."""
    hashes = {}
    for f in sorted((out / "histories").glob("*.parquet")):
        df = pd.read_parquet(f)
        digest = hashlib.sha256(df.drop(columns=["segment_id"]).to_numpy(np.float64).tobytes())
        digest.update("|".join(df["segment_id"].astype(str)).encode())
        hashes[f.stem] = digest.hexdigest()
    return hashes


def _tables(out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    return pd.read_parquet(out / "segments.parquet"), pd.read_parquet(out / "episodes.parquet")


def same_results(a: Path, b: Path) -> bool:
    """Whether two batch folders hold identical tables and histories."""
    for x, y in zip(_tables(a), _tables(b), strict=True):
        if not x.equals(y):
            return False
    return history_hashes(a) == history_hashes(b)


def pool_workers(pid: int) -> list[int]:
    """Process ids of the spawned pool workers of process ``pid`` (from ``/proc``)."""
    kids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and "spawn_main" in cmd:
            kids.append(int(entry.name))
    return kids


def _start(sweep: Path, out: Path, workers: int) -> subprocess.Popen[bytes]:
    code = (
        "from sbw_eval.batch.engine import run_batch; "
        f"run_batch({str(sweep)!r}, {str(out)!r}, workers={workers})"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def _wait_for(out: Path, runs: int, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        done = list((out / "runs").glob("*.json")) if (out / "runs").is_dir() else []
        if len(done) >= runs:
            return
        if proc.poll() is not None:
            raise SimulationError(f"the batch in {out} ended before it could be interrupted")
        time.sleep(0.05)
    raise SimulationError(f"the batch in {out} made no progress in {timeout_s:g} s")


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def run_reliability(
    sweep: str | Path, out_root: str | Path, workers: int = 2, timeout_s: float = 600.0
) -> dict[str, Any]:
    """Run the three batches of the module docstring and return the figures.

    Parameters
    ----------
    sweep
        Sweep file (``scenarios/sweeps/reliability.toml``: 28 runs, one
        deliberately broken SUMO scenario).
    out_root
        Folder for the three batch folders.
    workers
        Worker processes, ≥ 2 (a worker is killed).
    timeout_s
        Longest wait for a batch [s].
    """
    root = Path(out_root)
    sweep = Path(sweep).resolve()
    clean = root / "uninterrupted"
    summary = run_batch(sweep, clean, workers=workers)
    episodes = pd.read_parquet(clean / "episodes.parquet")
    failed = episodes[episodes["status"] == "failed"]

    crashed = root / "worker_killed"
    proc = _start(sweep, crashed, workers)
    _wait_for(crashed, 3, proc, timeout_s)
    victims = pool_workers(proc.pid)[:1]
    for pid in victims:
        _kill(pid)
    worker_rc = proc.wait(timeout=timeout_s)
    book = pd.read_csv(crashed / "runs.csv")
    retried = int((book["reruns_after_crash"] > 0).sum())

    resumed = root / "parent_killed"
    proc = _start(sweep, resumed, workers)
    _wait_for(resumed, max(3, summary.total // 3), proc, timeout_s)
    orphans = pool_workers(proc.pid)
    _kill(proc.pid)
    proc.wait()
    for pid in orphans:
        _kill(pid)
    truncated_before = not (resumed / "episodes.parquet").exists()
    again = run_batch(sweep, resumed, workers=workers)

    leftovers = [str(p) for d in (clean, crashed, resumed) for p in d.rglob(".*.tmp-*")]
    return {
        "runs": summary.total,
        "failed_runs": len(failed),
        "failed_errors": sorted(set(failed["error"])),
        "worker_killed": bool(victims),
        "worker_killed_batch_exit_status": int(worker_rc),
        "runs_retried_after_worker_crash": retried,
        "parent_killed_before_tables": truncated_before,
        "resume_skipped_runs": again.skipped,
        "resume_ran_runs": again.ran,
        "identical_after_worker_crash": same_results(clean, crashed),
        "identical_after_resume": same_results(clean, resumed),
        "histories_hashed": len(history_hashes(clean)),
        "temporary_files_left": leftovers,
    }
