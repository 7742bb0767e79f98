"""``sbw-eval reliability``: a batch survives crashes, signals and damage with the same tables.

Runs one sweep several times and compares every result with the first:

1. **uninterrupted**: the batch as it should run;
2. **worker killed**: a batch in a child process whose pool worker is sent
   SIGKILL once a few runs are done — the pool is rebuilt, the runs the worker
   carried are retried, the batch finishes by itself;
3. **parent killed**: a batch in a child process (``sbw-eval batch``) that is
   sent SIGKILL itself part-way; its workers and the resource tracker must
   end by themselves (the seconds until none is alive are measured), then
   the batch is resumed in this process;
4. **parent terminated**: the same with SIGTERM — exit status 143, one line
   on stderr, no traceback, no temporary file; while it runs, a second batch
   into the same folder is refused naming its PID; then resumed;
5. **damaged files**: in a finished folder one history is truncated and one
   run record is overwritten with ``[1, 2]``; the rerun must rerun exactly
   those two runs and give the same tables;
6. **folders the batch does not own**: a folder holding a user's
   ``episodes.csv``, and the finished batch folder given a different sweep,
   are refused and left byte for byte as they were.

With ``engine="ray"`` every batch runs on the Ray engine's own local
cluster and the worker killed in 2 is a Ray worker running a run (the
engine reruns it without charging an attempt); the figures are the same.

Figures: runs, failed runs and their errors, the runs retried after the
worker crash, the runs the resumes skipped, whether the final tables and the
stored time histories (SHA-256 of their values) are identical, the seconds
until no process of a SIGKILLed batch is alive, and whether any temporary
file was left behind.  Linux only (child processes are found through
``/proc``).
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

from sbw_eval.batch.engine import descendants, pool_workers, run_batch, temporary_files
from sbw_eval.errors import ConfigFileError, SimulationError

PROJECT_ROOT = Path(__file__).resolve().parents[2]
"""The project's root: the child batches import this code, not another install."""

GONE_LIMIT_S = 30.0
"""Longest wait for the processes of a killed batch to end [s]."""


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


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def seconds_until_gone(pids: list[int], limit_s: float = GONE_LIMIT_S) -> float | None:
    """Seconds until none of ``pids`` is alive (``None``: some still are after ``limit_s``)."""
    start = time.monotonic()
    while time.monotonic() - start < limit_s:
        if not any(_alive(p) for p in pids):
            return round(time.monotonic() - start, 2)
        time.sleep(0.02)
    return None


def _start(sweep: Path, out: Path, workers: int, engine: str) -> subprocess.Popen[bytes]:
    """``sbw-eval batch`` in a child process (stderr kept for its last line)."""
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "sbw_eval.cli", "batch", str(sweep), "--out", str(out),
         "--workers", str(workers), "--engine", engine, "--json"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
    )  # fmt: skip


def busy_workers(batch_pid: int, engine: str) -> list[int]:
    """Worker processes of the batch process ``batch_pid`` (Ray: those running a task)."""
    if engine == "local":
        return pool_workers(batch_pid)
    from sbw_eval.batch.ray_engine import _comm

    # a busy Ray worker is titled after its task ("ray::execute_run", cut to 15 bytes)
    return [p for p in descendants(batch_pid) if _comm(p).startswith("ray::execute")]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _refused(sweep: Path, out: Path) -> str | None:
    """The error of a batch into ``out`` if it is refused and ``out`` is unchanged (else None)."""
    before = _snapshot(out)
    try:
        run_batch(sweep, out)
    except ConfigFileError as err:
        return str(err) if _snapshot(out) == before else None
    return None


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
    sweep: str | Path, out_root: str | Path, workers: int = 2, timeout_s: float = 600.0,
    engine: str = "local",
) -> dict[str, Any]:  # fmt: skip
    """Run the three batches of the module docstring and return the figures.

    Parameters
    ----------
    sweep
        Sweep file (``scenarios/sweeps/reliability.toml``: 28 runs, one
        deliberately broken SUMO scenario; the folder-ownership figure
        writes a variant of it with ``seeds = [7]``).
    out_root
        Folder for the three batch folders.
    workers
        Worker processes, ≥ 2 (a worker is killed).
    timeout_s
        Longest wait for a batch [s].
    engine
        ``"local"`` or ``"ray"`` (the engine's own local cluster): every
        batch runs on it, and the worker killed is a Ray worker running a
        task.
    """
    root = Path(out_root)
    sweep = Path(sweep).resolve()
    clean = root / "uninterrupted"
    summary = run_batch(sweep, clean, workers=workers, engine=engine)
    episodes = pd.read_parquet(clean / "episodes.parquet")
    failed = episodes[episodes["status"] == "failed"]
    crashed, resumed = root / "worker_killed", root / "parent_killed"
    terminated, damaged = root / "parent_terminated", root / "damaged"
    worker = _worker_killed(sweep, crashed, workers, engine, timeout_s)
    parent = _parent_killed(sweep, resumed, workers, engine, timeout_s, summary.total)
    sigterm = _parent_terminated(sweep, terminated, workers, engine, timeout_s, summary.total)
    damage = _damaged(sweep, damaged, workers, engine)
    users, other = _foreign_folder(root), _other_sweep(root, sweep)
    folders = (clean, crashed, resumed, terminated, damaged)
    leftovers = [str(p) for d in folders for p in temporary_files(d)]
    return {
        "engine": engine,
        "runs": summary.total,
        "failed_runs": len(failed),
        "failed_errors": sorted(set(failed["error"])),
        **worker,
        **parent,
        "identical_after_worker_crash": same_results(clean, crashed),
        "identical_after_resume": same_results(clean, resumed),
        **sigterm,
        "identical_after_sigterm_resume": same_results(clean, terminated),
        **damage,
        "identical_after_damage_rerun": same_results(clean, damaged),
        "users_folder_refused": _refused(sweep, users),
        "other_sweep_refused": _refused(other, clean),
        "histories_hashed": len(history_hashes(clean)),
        "temporary_files_left": leftovers,
    }


def _worker_killed(
    sweep: Path, crashed: Path, workers: int, engine: str, timeout_s: float
) -> dict[str, Any]:
    """One busy worker SIGKILLed after three runs: its run is rerun, uncharged."""
    proc = _start(sweep, crashed, workers, engine)
    _wait_for(crashed, 3, proc, timeout_s)
    victims = busy_workers(proc.pid, engine)[:1]
    for pid in victims:
        _kill(pid)
    worker_rc = proc.wait(timeout=timeout_s)
    if not (crashed / "runs.csv").exists():
        tail = proc.stderr.read().decode(errors="replace")[-2000:] if proc.stderr else ""
        raise RuntimeError(
            f"the batch with a killed worker ended with status {worker_rc} and no runs.csv: {tail}"
        )
    book = pd.read_csv(crashed / "runs.csv")
    return {
        "worker_killed": bool(victims),
        "worker_killed_batch_exit_status": int(worker_rc),
        "runs_retried_after_worker_crash": int((book["reruns_after_crash"] > 0).sum()),
    }


def _parent_killed(
    sweep: Path, resumed: Path, workers: int, engine: str, timeout_s: float, total: int
) -> dict[str, Any]:
    """The batch process SIGKILLed a third of the way, then the same command resumed."""
    proc = _start(sweep, resumed, workers, engine)
    _wait_for(resumed, max(3, total // 3), proc, timeout_s)
    killed_family = descendants(proc.pid)
    _kill(proc.pid)
    proc.wait()
    gone_s = seconds_until_gone(killed_family)
    for pid in killed_family:  # only if they outlived the limit (the figure then says None)
        _kill(pid)
    truncated_before = not (resumed / "episodes.parquet").exists()
    again = run_batch(sweep, resumed, workers=workers, engine=engine)
    return {
        "parent_killed_before_tables": truncated_before,
        "parent_killed_processes": len(killed_family),
        "seconds_until_no_batch_process_alive": gone_s,
        "resume_skipped_runs": again.skipped,
        "resume_ran_runs": again.ran,
    }


def _parent_terminated(
    sweep: Path, terminated: Path, workers: int, engine: str, timeout_s: float, total: int
) -> dict[str, Any]:
    """A second batch on a busy folder refused, then SIGTERM and a resume."""
    proc = _start(sweep, terminated, workers, engine)
    _wait_for(terminated, max(3, total // 3), proc, timeout_s)
    family = descendants(proc.pid)
    try:
        run_batch(sweep, terminated, workers=1)
        second = "ran"
    except ConfigFileError as err:
        second = str(err)
    proc.send_signal(signal.SIGTERM)
    _, err_bytes = proc.communicate(timeout=timeout_s)
    stderr = err_bytes.decode(errors="replace").strip().splitlines()
    term_gone_s = seconds_until_gone(family)
    term_tmp = [str(p) for p in temporary_files(terminated)]
    after_term = run_batch(sweep, terminated, workers=workers, engine=engine)
    return {
        "second_batch_refused": second,
        "sigterm_exit_status": proc.returncode,
        "sigterm_message": stderr[-1] if stderr else "",
        "sigterm_traceback": any("Traceback" in line for line in stderr),
        "sigterm_seconds_until_no_batch_process_alive": term_gone_s,
        "sigterm_temporary_files": term_tmp,
        "sigterm_resume_skipped_runs": after_term.skipped,
    }


def _damaged(sweep: Path, damaged: Path, workers: int, engine: str) -> dict[str, Any]:
    """A finished folder with a truncated history and a garbled record, run again."""
    run_batch(sweep, damaged, workers=workers, engine=engine)
    histories = sorted((damaged / "histories").glob("*.parquet"))
    victim = histories[0]
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    (damaged / "runs" / f"{histories[1].stem}.json").write_text("[1, 2]")
    repaired = run_batch(sweep, damaged, workers=workers, engine=engine)
    return {"damaged_runs_rerun": repaired.ran - repaired.failed}  # failed runs retried too


def _foreign_folder(root: Path) -> Path:
    """A folder holding a user's own table under a batch table's name."""
    users = root / "users_folder"
    users.mkdir(parents=True, exist_ok=True)
    (users / "episodes.csv").write_text("the user's,own table\n1,2\n")
    return users


def _other_sweep(root: Path, sweep: Path) -> Path:
    """A variant of ``sweep`` (``seeds = [7]``), to be refused on the clean batch's folder."""
    other = root / "other_sweep.toml"
    other.write_text(
        sweep.read_text().replace("seeds = [0, 1]", "seeds = [7]")
        .replace('"reliability/', f'"{sweep.parent}/reliability/')
        .replace('"../catalogue/', f'"{sweep.parent.parent}/catalogue/')
    )  # fmt: skip
    return other
