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
import ctypes
import errno
import fcntl
import hashlib
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import pandas as pd

from sbw_eval.batch import provenance
from sbw_eval.batch.folder_guard import open_lock_file, refuse_symlinked_state
from sbw_eval.batch.layout import (
    AXIS_OVERRIDES,
    CONTROLLERS_FILE,
    PASSIVITY_CHOICES,
    PASSIVITY_CURVES,
    PASSIVITY_SETUP,
    STATE_DIR,
    file_digest,
    manifest_path,
    tmp_dir_of,
)
from sbw_eval.batch.ray_engine import ClusterGone
from sbw_eval.batch.runner import (
    EPISODE_COLUMNS,
    failed_episode,
    hard_limit_s,
    json_safe,
    timeout_error,
)
from sbw_eval.errors import (
    ClusterLost,
    ConfigFileError,
    Interrupted,
    ParameterError,
    SimulationError,
)
from sbw_eval.validation import positive_int
from scenarios.sweep import Run, load_sweep

ENGINES = ("local", "ray")
"""Batch engines: a local process pool, or Ray (local by default, or a cluster)."""

LEFTOVER_WORKER_WAIT_S = 10.0
"""Longest wait for the workers of an earlier, killed batch to end before starting [s]."""

WATCHDOG_PERIOD_S = 0.2
"""How often a pool worker checks that its parent is alive [s]."""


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


# ------------------------------------------------------------------ atomic files
def atomic_write(path: Path, write: Callable[[Path], Any], tmp_dir: Path) -> dict[str, Any]:
    """Write ``path`` through ``write(tmp)`` then rename: never a truncated file.

    Parameters
    ----------
    path
        The file to write.
    write
        Writes the content to the path it is given.
    tmp_dir
        Folder of the temporary file (the batch's own, on the same file system).

    Returns
    -------
    dict
        :func:`file_digest` of the written file.
    """
    tmp = tmp_dir / f"{os.getpid()}-{threading.get_ident()}-{path.name}"
    try:
        write(tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        digest = file_digest(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return digest


def _write_json(path: Path, data: Any, tmp_dir: Path) -> None:
    text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False)
    atomic_write(path, lambda p: p.write_text(text), tmp_dir)


def _write_table(df: pd.DataFrame, stem: Path, tmp_dir: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for suffix, write in (
        (".parquet", lambda p: df.to_parquet(p, index=False)),
        (".csv", lambda p: df.to_csv(p, index=False)),
    ):
        target = stem.with_suffix(suffix)
        out[target.name] = {**atomic_write(target, write, tmp_dir), "rows": len(df)}
    return out


def temporary_files(out_dir: str | Path) -> list[Path]:
    """Temporary files left in a batch folder (none after a batch ends or is stopped)."""
    tmp = tmp_dir_of(Path(out_dir))
    return sorted(tmp.iterdir()) if tmp.is_dir() else []


# ------------------------------------------------------------------ one run (in a worker)
_BLAS_THREADS: list[Any] = []
"""The :func:`threadpoolctl.threadpool_limits` of this worker process, once set."""


def _one_blas_thread() -> None:
    """Limit the BLAS of numpy and scipy to one thread in this process (once).

    The workers are the batch's parallelism (one per core); a run's linear
    algebra is on matrices of 3 × 3 to a few thousand × 3 (the rack loop's
    exponentials and eigenvalues, the estimator's least squares), where
    OpenBLAS's thread hand-off costs more than the product: with its default
    pool (one thread per core) a one-second run cost 145 ms of CPU instead of
    44 ms, 70 % of it in ``scipy.linalg.expm`` of 3 × 3 matrices
    (docs/batch-engine.md).  The results do not depend on it (the tables are
    the same, tested).
    """
    if not _BLAS_THREADS:
        import scipy.linalg
        from threadpoolctl import threadpool_limits

        scipy.linalg.get_blas_funcs("gemm")  # scipy's BLAS loaded, so that the limit reaches it
        _BLAS_THREADS.append(threadpool_limits(limits=1, user_api="blas"))


def execute_run(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one sweep row and store its files.

    Called in a worker process (or a Ray task), whose BLAS it limits to one
    thread (:func:`_one_blas_thread`).  Exceptions propagate to the engine,
    which retries or records them.

    Returns
    -------
    dict
        ``run_id``, ``episode`` (the row), ``wall_s``, ``drive_cpu_s`` (CPU
        time of the driver's decisions and the env's steps [s],
        :class:`~sbw_eval.batch.runner.RunResult`) and ``files``: per stored
        file (``segments``, ``history``) its SHA-256, size and rows.
    """
    import pyarrow.parquet as pq

    from sbw_eval.batch.runner import run_scenario
    from sbw_eval.history import write_stored_history
    from scenarios.schema import scenario_from_dict

    _one_blas_thread()
    out = Path(payload["out_dir"])
    tmp = tmp_dir_of(out)
    run_id = payload["run_id"]
    scenario = scenario_from_dict(payload["scenario"], f"<run {run_id}>")
    result = run_scenario(scenario, run_id, payload["surface"])
    rows: list[int] = []  # the stored history is written a row group at a time
    segments = result.segments_table()  # what result.segments.to_parquet(index=False) writes
    files = {
        "history": {
            **atomic_write(out / "histories" / f"{run_id}.parquet",
                           lambda p: rows.append(write_stored_history(result.history, p)), tmp),
            "rows": rows[-1],
        },
        "segments": {
            **atomic_write(out / "runs" / f"{run_id}.segments.parquet",
                           lambda p: pq.write_table(segments, p, compression="snappy"), tmp),
            "rows": segments.num_rows,
        },
    }  # fmt: skip
    return {"run_id": run_id, "episode": result.episode, "wall_s": result.wall_s,
            "drive_cpu_s": result.drive_cpu_s, "files": files}  # fmt: skip


def _payload(run: Run, out_dir: Path) -> dict[str, Any]:
    return {
        "run_id": run.run_id,
        "surface": run.surface,
        "scenario": run.scenario.model_dump(mode="json"),
        "out_dir": str(out_dir),
    }


def _record(
    out_dir: Path, run: Run, episode: dict[str, Any], attempts: int | None, wall_s: float,
    reruns: int = 0, files: dict[str, Any] | None = None,
) -> None:  # fmt: skip
    _write_json(
        out_dir / "runs" / f"{run.run_id}.json",
        provenance.seal(
            {
                "episode": json_safe(episode),
                "attempts": attempts,
                "reruns_after_crash": reruns,
                "wall_s": wall_s,
                "files": files or {},
                **provenance.record_fields(run),  # where it comes from
            }
        ),
        tmp_dir_of(out_dir),
    )


RUN_FILES = {"segments": "runs/{}.segments.parquet", "history": "histories/{}.parquet"}
"""The stored files of a finished run, relative to the batch folder."""


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def read_record(out_dir: Path, run_id: str) -> dict[str, Any] | None:
    """The run record ``runs/<run_id>.json`` if it is present and sound, else ``None``.

    Sound: a JSON object with the episode row (every column, this run's id,
    status ``ok`` or ``failed``), counts, wall time and, for an ok run, the
    SHA-256, size and rows of its two files.
    """
    path = out_dir / "runs" / f"{run_id}.json"
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or not provenance.is_sealed(rec):  # edited: not trusted
        return None
    ep = rec.get("episode")
    if not isinstance(ep, dict) or any(c not in ep for c in EPISODE_COLUMNS):
        return None
    if ep["run_id"] != run_id or ep["status"] not in ("ok", "failed"):
        return None
    if not (rec.get("attempts") is None or _is_count(rec.get("attempts"))):
        return None
    if not _is_count(rec.get("reruns_after_crash", 0)):
        return None
    wall = rec.get("wall_s")
    if isinstance(wall, bool) or not isinstance(wall, int | float):
        return None
    files = rec.get("files")
    if not isinstance(files, dict):
        return None
    if ep["status"] == "ok":
        for key in RUN_FILES:
            f = files.get(key)
            if not (
                isinstance(f, dict)
                and isinstance(f.get("sha256"), str)
                and _is_count(f.get("bytes"))
                and _is_count(f.get("rows"))
            ):
                return None
        if files["segments"]["rows"] != ep["n_segments"]:
            return None
    return rec


def _parquet_rows(path: Path) -> int | None:
    import pyarrow.parquet as pq

    try:
        return int(pq.ParquetFile(path).metadata.num_rows)
    except Exception:  # any reader failure: truncated, not parquet
        return None


def verify_run_files(out_dir: Path, run_id: str, rec: dict[str, Any]) -> str | None:
    """Why the files of an ok run do not match its record (``None``: they match)."""
    for key, pattern in RUN_FILES.items():
        path = out_dir / pattern.format(run_id)
        want = rec["files"][key]
        if not path.is_file():
            return f"{path} is missing"
        try:
            have = file_digest(path)
        except OSError as err:
            return f"{path} cannot be read ({err.strerror})"
        if have != {"sha256": want["sha256"], "bytes": want["bytes"]}:
            return f"{path} differs from its record (size or SHA-256)"
        if _parquet_rows(path) != want["rows"]:
            return f"{path} does not hold the {want['rows']} rows of its record"
    return None


def _done(out_dir: Path, run: Run) -> bool:
    """Whether a run is finished: a sound ok record whose files match it."""
    rec = read_record(out_dir, run.run_id)
    if rec is None or rec["episode"]["status"] != "ok":
        return False
    if rec.get("inputs") != provenance.run_inputs(run.scenario):  # a file it read changed
        return False
    return verify_run_files(out_dir, run.run_id, rec) is None


# ------------------------------------------------------------------ workers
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


# ------------------------------------------------------------------ compiled code
COMPILED_SOURCE_DIRS = ("sbw_eval/stack", "envs")
"""Packages (relative to the repository root) whose functions numba compiles and caches."""

_ROOT = Path(__file__).resolve().parents[2]
_STAMP = _ROOT / "sbw_eval" / "__pycache__" / "numba_sources.sha256"


def compiled_sources_digest(root: Path = _ROOT) -> str:
    """SHA-256 over the path and text of every source file of :data:`COMPILED_SOURCE_DIRS`."""
    digest = hashlib.sha256()
    for folder in COMPILED_SOURCE_DIRS:
        for path in sorted((root / folder).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def refresh_numba_cache(root: Path = _ROOT, stamp: Path = _STAMP) -> bool:
    """Drop numba's on-disk cache of the compiled packages when any of their sources changed.

    numba keys a cached function on its own file only: an edit to a
    function it calls in another file leaves the cache in use, stale.  The
    digest of all the compiled sources (:func:`compiled_sources_digest`) is
    kept in a stamp file; when it differs, every ``*.nbi``/``*.nbc`` file under
    the packages' ``__pycache__`` folders is deleted and the code recompiles.

    Returns
    -------
    bool
        Whether the cache was dropped.
    """
    digest = compiled_sources_digest(root)
    try:
        if stamp.read_text().strip() == digest:
            return False
    except OSError:
        pass
    for folder in COMPILED_SOURCE_DIRS:
        for pattern in ("*.nbi", "*.nbc"):
            for path in (root / folder).rglob(f"__pycache__/{pattern}"):
                path.unlink(missing_ok=True)
    stamp.parent.mkdir(parents=True, exist_ok=True)
    tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
    tmp.write_text(digest + "\n")
    os.replace(tmp, stamp)  # atomic: a concurrent batch reads the old or the new stamp
    return True


def compile_before_fan_out() -> None:
    """Compile (or load) every per-decision compiled function once, in this process.

    Runs a 0.1 s own-road episode over gravel (the serial kernel, its state
    set-up, the env glue, the running truth, the gravel filter) and the SUMO
    lane helpers.  Run by the fork server (:mod:`sbw_eval.batch.warm`), whose
    workers inherit the code; before spawned workers, so that they find
    numba's disk cache warm and load the code instead of all compiling it at
    once.  numba writes a cache file under a temporary name and renames it,
    so workers that do compile something concurrently never read a torn file.
    """
    import numpy as np

    from envs.road_env import SbwRoadEnv
    from envs.road_geometry import RoadSpec
    from envs.sumo_net import compile_lane_helpers

    road = RoadSpec(segments=((1.0, "gravel"), (1.0, "curb"), (1600.0, "dry")))
    env = SbwRoadEnv(road=road, duration_s=0.1)
    env.reset(seed=0)
    zero = np.zeros(1, dtype=np.float32)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(zero)
        done = term or trunc
    compile_lane_helpers()


PRELOAD_MODULES = (
    "sbw_eval.batch.engine",
    "sbw_eval.batch.runner",
    "sbw_eval.history",
    "sbw_eval.metrics.segments",
    "scenarios.adapters",
    "scenarios.schema",
    "envs.road_env",
    "envs.highway",
    "envs.sumo_env",
    "sbw_eval.batch.warm",
)
"""Modules the fork server imports before it forks workers: what a run imports, every env,
and :mod:`sbw_eval.batch.warm` (the compiled code)."""


# ------------------------------------------------------------------ engines
def _error_text(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


DETERMINISTIC_ERRORS = (ConfigFileError, ParameterError)
"""Errors a retry cannot cure (bad input found only at run time): recorded at once."""


def _run_local(
    runs: list[Run], out_dir: Path, workers: int, max_attempts: int, tick: Callable[[], None]
) -> int:
    """Process-pool engine; returns the number of failed runs.

    A crashed worker breaks the whole pool, and the pool does not say which
    run it was carrying.  The runs in flight then become *suspects*: they are
    not charged an attempt, and each reruns alone in the next pool.  A
    suspect that crashes the pool while running alone is the culprit and is
    charged; one that completes is cleared.
    """
    refresh_numba_cache()
    method = start_method()
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":  # the server compiles (or loads) the code for its workers
        ctx.set_forkserver_preload(list(PRELOAD_MODULES))  # read when the server starts
    elif workers > 1 and len(runs) > 1:
        compile_before_fan_out()  # spawned workers load it instead of all compiling it at once
    attempts = {r.run_id: 0 for r in runs}
    reruns = {r.run_id: 0 for r in runs}
    suspects: set[str] = set()
    queue = list(runs)
    failed = 0

    def fail(run: Run, error: str) -> None:
        nonlocal failed
        _record(out_dir, run, failed_episode(run.row(), error), attempts[run.run_id], 0.0,
                reruns[run.run_id])  # fmt: skip
        failed += 1
        tick()

    init_args = (os.getpid(), str(out_dir / STATE_DIR / "workers.lock"))
    while queue:
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=init_args
        )
        in_flight: dict[Future[dict[str, Any]], Run] = {}
        deadline: dict[Future[dict[str, Any]], float] = {}  # a hung run's worker is killed
        broken = False
        try:
            while (queue or in_flight) and not broken:
                while queue and len(in_flight) < workers:
                    if queue[0].run_id in suspects and in_flight:
                        break  # a suspect runs alone
                    run = queue.pop(0)
                    try:
                        fut = pool.submit(execute_run, _payload(run, out_dir))
                    except BrokenProcessPool:  # a worker died since the last result came in
                        queue.insert(0, run)  # not submitted: no attempt
                        broken = True
                        break
                    attempts[run.run_id] += 1
                    in_flight[fut] = run
                    deadline[fut] = time.monotonic() + hard_limit_s(run.scenario)
                    if run.run_id in suspects:
                        break
                if broken and not in_flight:
                    break
                left_s = min(deadline[f] for f in in_flight) - time.monotonic()
                done, _ = wait(in_flight, timeout=max(left_s, 0.0), return_when=FIRST_COMPLETED)
                if not done:  # a run past its limit and grace: stop its worker (and the pool's)
                    if all(time.monotonic() < deadline[f] for f in in_flight):
                        continue
                    _stop_pool(pool)
                    for fut, run in list(in_flight.items()):
                        if time.monotonic() >= deadline[fut]:
                            fail(run, timeout_error(hard_limit_s(run.scenario)))
                        else:  # not the one that hung: back in the queue, no attempt charged
                            attempts[run.run_id] -= 1
                            queue.insert(0, run)
                    in_flight.clear()
                    broken = True
                    break
                for fut in done:
                    run = in_flight.pop(fut)
                    err = fut.exception()
                    if err is None:
                        res = fut.result()
                        suspects.discard(run.run_id)
                        _record(out_dir, run, res["episode"], attempts[run.run_id],
                                res["wall_s"], reruns[run.run_id], res["files"])  # fmt: skip
                        tick()
                    elif isinstance(err, BrokenProcessPool):
                        broken = True
                        in_flight[fut] = run  # handled with the others below
                    elif isinstance(err, DETERMINISTIC_ERRORS):
                        fail(run, _error_text(err))
                    elif attempts[run.run_id] < max_attempts:
                        queue.insert(0, run)
                    else:
                        fail(run, _error_text(err))
            if broken:
                alone = len(in_flight) == 1
                for run in in_flight.values():
                    reruns[run.run_id] += 1
                    if not alone:  # not known to be the culprit: this attempt does not count
                        attempts[run.run_id] -= 1
                        suspects.add(run.run_id)
                        queue.insert(0, run)
                    elif attempts[run.run_id] < max_attempts:
                        suspects.add(run.run_id)
                        queue.insert(0, run)
                    else:
                        fail(run, "worker process crashed (killed or segfault) on every attempt")
        except BaseException:  # interrupted (signal) or the engine failed: no worker outlives it
            _stop_pool(pool)
            raise
        pool.shutdown(wait=not broken, cancel_futures=True)
    return failed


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


# ------------------------------------------------------------------ the batch
def _assemble(
    out_dir: Path, runs: Iterable[Run], overrides: dict[str, list[Any]] | None = None
) -> None:
    runs = list(runs)
    tmp = tmp_dir_of(out_dir)
    episodes, segments, book = [], [], []
    for run in runs:
        rec = read_record(out_dir, run.run_id)
        if rec is None:
            raise SimulationError(
                f"{out_dir / 'runs' / (run.run_id + '.json')}: run record damaged during the "
                "batch; run the same command again to rerun it"
            )
        episodes.append(rec["episode"])
        book.append(
            {
                "run_id": run.run_id,
                "attempts": rec["attempts"],
                "reruns_after_crash": rec.get("reruns_after_crash", 0),
                "wall_s": rec["wall_s"],
            }
        )
        seg_file = out_dir / "runs" / f"{run.run_id}.segments.parquet"
        if rec["episode"]["status"] == "ok":
            if not seg_file.is_file():  # e.g. Ray workers on a cluster without a shared folder
                raise SimulationError(
                    f"run {run.run_id} is ok but its segment table {seg_file} is missing "
                    "(on a Ray cluster the output folder must be shared by every node)"
                )
            segments.append(pd.read_parquet(seg_file))
    ep = pd.DataFrame(episodes, columns=list(EPISODE_COLUMNS))
    ep["diverged_at_s"] = ep["diverged_at_s"].astype(float)  # null (not diverged) → NaN
    ep["duration_s"] = ep["duration_s"].astype(float)
    ep["max_abs_lateral_offset_m"] = ep["max_abs_lateral_offset_m"].astype(float)
    manifest = _write_table(ep, out_dir / "episodes", tmp)
    if segments:
        seg = pd.concat(segments, ignore_index=True)
    else:
        from sbw_eval.metrics.segments import SEGMENT_COLUMNS

        seg = pd.DataFrame(columns=list(SEGMENT_COLUMNS))
    manifest.update(_write_table(seg, out_dir / "segments", tmp))
    from sbw_eval.studies.passivity_gamma import passivity_vs_gamma

    curves, choices, setup = passivity_vs_gamma(seg)  # stored: the report reads, never computes
    manifest.update(_write_table(curves, out_dir / PASSIVITY_CURVES, tmp))
    manifest.update(_write_table(choices, out_dir / PASSIVITY_CHOICES, tmp))
    manifest[PASSIVITY_SETUP] = atomic_write(
        out_dir / PASSIVITY_SETUP,
        lambda p: p.write_text(json.dumps(setup, indent=2, ensure_ascii=False), encoding="utf-8"),
        tmp,
    )
    bk = pd.DataFrame(book)
    manifest["runs.csv"] = {
        **atomic_write(out_dir / "runs.csv", lambda p: bk.to_csv(p, index=False), tmp),
        "rows": len(bk),
    }
    from sbw_eval.batch.declared import declarations_text

    declared = declarations_text(r.scenario.controller for r in runs)
    manifest[CONTROLLERS_FILE] = atomic_write(
        out_dir / CONTROLLERS_FILE, lambda p: p.write_text(declared, encoding="utf-8"), tmp
    )
    axes = json.dumps(overrides or {}, indent=2, sort_keys=True)
    manifest[AXIS_OVERRIDES] = atomic_write(
        out_dir / AXIS_OVERRIDES, lambda p: p.write_text(axes, encoding="utf-8"), tmp
    )
    _write_json(manifest_path(out_dir), manifest, tmp)


# ------------------------------------------------------------------ the folder
def _sweep_ids(out: Path) -> list[str] | None:
    """Run ids of the batch folder's ``sweep.json`` (``None``: absent or not a batch's)."""
    try:
        data = json.loads((out / "sweep.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, list) or not all(
        isinstance(r, dict) and isinstance(r.get("run_id"), str) for r in data
    ):
        return None
    return [r["run_id"] for r in data]


def check_output_folder(out: Path, runs: list[Run]) -> None:
    """Refuse an output folder the batch does not own (nothing is written).

    Accepted: a missing or empty folder, or a batch folder of the same
    sweep (resumed).

    Raises
    ------
    ConfigFileError
        ``out`` is not a folder, is under a file, is a non-empty folder that
        is not a batch folder, or holds a batch of a different sweep.
    """
    for parent in (out, *out.parents):
        if parent.exists():
            if not parent.is_dir():
                where = "is a file" if parent == out else f"is under the file {parent}"
                raise ConfigFileError(str(out), f"output path {where}; give a folder")
            break
    if not out.is_dir():
        return
    try:
        entries = [e.name for e in out.iterdir()]
    except OSError as err:
        raise ConfigFileError(str(out), f"cannot list the output folder ({err.strerror})") from None
    if not entries:
        return
    ids = _sweep_ids(out)
    if ids is None:
        if (out / "sweep.json").exists():
            raise ConfigFileError(
                str(out / "sweep.json"),
                "cannot be read as a batch's sweep; give a new --out folder (or delete this "
                "folder to start the batch again)",
            )
        if (out / STATE_DIR).is_dir() and set(entries) <= {STATE_DIR, "runs", "histories"}:
            return  # a batch of ours stopped before it wrote sweep.json
        shown = ", ".join(sorted(entries)[:3]) + (", …" if len(entries) > 3 else "")
        raise ConfigFileError(
            str(out),
            f"is not empty ({shown}) and is not a batch folder (no sweep.json); the batch "
            "writes only into an empty folder or its own: give a new or empty --out folder",
        )
    new = [r.run_id for r in runs]
    if ids != new:
        common = len(set(ids) & set(new))
        raise ConfigFileError(
            str(out),
            f"holds a batch of a different sweep ({len(ids)} runs, {common} of them in this "
            f"sweep of {len(new)}); give a new --out folder, or delete this one to replace it",
        )


def _writable_folder(out: Path) -> None:
    """Create ``out`` and the engine's folders; an OS refusal names the folder."""
    refuse_symlinked_state(out)
    try:
        for sub in (STATE_DIR, f"{STATE_DIR}/tmp"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        probe = tmp_dir_of(out) / f"{os.getpid()}-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ConfigFileError(
            str(out), f"cannot write the output folder ({err.strerror or err}); give a writable one"
        ) from None


@contextlib.contextmanager
def batch_lock(out: Path) -> Iterator[None]:
    """Hold the exclusive lock of a batch folder; wait for leftover workers; clean temp files.

    Raises
    ------
    ConfigFileError
        Another batch holds the lock (its PID is named), or workers of an
        earlier batch are still alive after :data:`LEFTOVER_WORKER_WAIT_S`.
    """
    path = out / STATE_DIR / "lock"
    fd = open_lock_file(path)  # a symbolic link is refused, its target untouched
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise ConfigFileError(
                str(out),
                f"another batch (PID {holder}) is running into this folder; wait for it to "
                "end, or give another --out folder",
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        _wait_for_leftover_workers(out)
        for stale in temporary_files(out):  # their writers are gone: we hold the lock
            stale.unlink(missing_ok=True)
        yield
    finally:
        os.close(fd)  # releases the lock


def _wait_for_leftover_workers(out: Path) -> None:
    fd = open_lock_file(out / STATE_DIR / "workers.lock")
    try:
        deadline = time.monotonic() + LEFTOVER_WORKER_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise ConfigFileError(
                        str(out),
                        "worker processes of an earlier batch into this folder are still "
                        "running; end them, then run the command again",
                    ) from None
                time.sleep(0.05)
    finally:
        os.close(fd)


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


def _remove_temporary(out: Path) -> None:
    """Delete the temporary files a batch (or a killed worker) left in ``out``."""
    for stale in temporary_files(out):
        stale.unlink(missing_ok=True)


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
    _writable_folder(out)
    recorded = 0
    skipped = 0
    try:
        with _signals_raise(), batch_lock(out):
            check_output_folder(out, runs)  # again, under the lock
            tmp = tmp_dir_of(out)
            manifest = provenance.begin(
                out, allow_mixed_provenance, lambda path, data: _write_json(path, data, tmp)
            )  # a resume with another provenance is refused here, before anything is written
            for sub in ("runs", "histories"):
                (out / sub).mkdir(exist_ok=True)
            _write_json(
                out / "sweep.json",
                [{**r.row(), "resolved": r.scenario.model_dump(mode="json")} for r in runs],
                tmp,
            )
            todo = [r for r in runs if not _done(out, r)]
            skipped = len(runs) - len(todo)

            def count() -> None:
                nonlocal recorded
                recorded += 1

            if progress and todo:
                from rich.progress import Progress

                with Progress(transient=True) as bar:
                    task = bar.add_task(f"{len(todo)} runs", total=len(todo))

                    def tick() -> None:
                        count()
                        bar.advance(task)

                    failed = _dispatch(todo, out, engine, workers, max_attempts, ray_address, tick)
            else:
                failed = _dispatch(todo, out, engine, workers, max_attempts, ray_address, count)
            _assemble(out, runs, overrides)
            _remove_temporary(out)  # a worker killed mid-write leaves its file
    except ClusterGone as gone:  # the Ray engine lost its cluster: stopped like SIGTERM
        _remove_temporary(out)
        raise ClusterLost(
            f"{gone.reason}: batch stopped with {skipped + recorded} of {len(runs)} runs done; "
            f"run the same command again to resume ({out})"
        ) from None
    except (_Stop, KeyboardInterrupt) as stop:
        signum = stop.signum if isinstance(stop, _Stop) else int(signal.SIGINT)
        _remove_temporary(out)
        name = signal.Signals(signum).name
        raise Interrupted(
            signum,
            f"{name}: batch stopped with {skipped + recorded} of {len(runs)} runs done; "
            f"run the same command again to resume ({out})",
        ) from None
    here = provenance.current_provenance()
    mixed = {"provenances": manifest["provenances"]} if len(manifest["provenances"]) > 1 else {}
    return BatchSummary(out, len(runs), len(todo), skipped, failed, {"provenance": here, **mixed})


def _dispatch(
    todo: list[Run], out: Path, engine: str, workers: int, max_attempts: int,
    ray_address: str | None, tick: Callable[[], None],
) -> int:  # fmt: skip
    if not todo:
        return 0
    if engine == "ray":
        from sbw_eval.batch.ray_engine import run_ray

        return run_ray(todo, out, max_attempts, ray_address, tick)
    return _run_local(todo, out, workers, max_attempts, tick)
