"""``sbw-eval batch``: run an expanded sweep on a process pool or on Ray.

Guarantees:

* **Validation first**: the sweep and every scenario are loaded and checked
  before the output folder is created; a bad input writes nothing.
* **Deterministic**: a run's result depends only on its row of the sweep
  (its scenario and seed); the final tables are assembled in sweep order, so
  1 or N workers and the local or Ray engine give identical tables.  Wall
  times and attempt counts, which are not reproducible, go to ``runs.csv``
  only.
* **Resumable**: each finished run leaves ``runs/<run_id>.json`` (written
  last, after its segment table and history); a rerun skips the runs marked
  ``ok`` and retries the others.
* **Atomic**: every file is written to a temporary name in the same folder,
  flushed to disk and renamed (``os.replace``): never a truncated file.
* **Fault tolerant**: a run that raises is retried up to ``max_attempts``
  times (bad input found only at run time, ``ParameterError`` or
  ``ConfigFileError``, is recorded at once), then recorded as failed with
  its error; a crashed worker process (segfault, SIGKILL) breaks the pool:
  the runs in flight rerun one at a time in a new pool, and only the one
  that crashes again alone is charged an attempt.

Layout of the output folder::

    sweep.json            the expanded runs (parameters and resolved scenarios)
    runs/<run_id>.json    per-run status, episode row, attempts, wall time
    runs/<run_id>.segments.parquet
    histories/<run_id>.parquet   decimated time history (100 Hz)
    segments.parquet / .csv      all per-segment rows, sweep order
    episodes.parquet / .csv      one row per run, failed runs included
    runs.csv              bookkeeping: attempts and wall time per run
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sbw_eval.batch.runner import EPISODE_COLUMNS, failed_episode, json_safe
from sbw_eval.errors import ConfigFileError, ParameterError, SimulationError
from sbw_eval.validation import positive_int
from scenarios.sweep import Run, load_sweep

ENGINES = ("local", "ray")
"""Batch engines: a local process pool, or Ray (local by default, or a cluster)."""


@dataclass(frozen=True)
class BatchSummary:
    """What a batch did.

    Attributes
    ----------
    out_dir
        Output folder.
    total, ran, skipped, failed
        Runs in the sweep, runs executed now, runs already done, runs failed.
    """

    out_dir: Path
    total: int
    ran: int
    skipped: int
    failed: int


# ------------------------------------------------------------------ atomic files
def atomic_write(path: Path, write: Callable[[Path], Any]) -> None:
    """Write ``path`` through ``write(tmp)`` then rename: never a truncated file."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False)
    atomic_write(path, lambda p: p.write_text(text))


def _write_table(df: pd.DataFrame, stem: Path) -> None:
    atomic_write(stem.with_suffix(".parquet"), lambda p: df.to_parquet(p, index=False))
    atomic_write(stem.with_suffix(".csv"), lambda p: df.to_csv(p, index=False))


# ------------------------------------------------------------------ one run (in a worker)
def execute_run(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one sweep row and store its files; returns ``{"run_id", "wall_s"}``.

    Called in a worker process (or a Ray task).  Exceptions propagate to the
    engine, which retries or records them.
    """
    from sbw_eval.batch.runner import run_scenario
    from sbw_eval.history import stored_history
    from scenarios.schema import scenario_from_dict

    out = Path(payload["out_dir"])
    run_id = payload["run_id"]
    scenario = scenario_from_dict(payload["scenario"], f"<run {run_id}>")
    result = run_scenario(scenario, run_id, payload["surface"])
    hist = stored_history(result.history)
    atomic_write(out / "histories" / f"{run_id}.parquet", lambda p: hist.to_parquet(p, index=False))
    atomic_write(
        out / "runs" / f"{run_id}.segments.parquet",
        lambda p: result.segments.to_parquet(p, index=False),
    )
    return {"run_id": run_id, "episode": result.episode, "wall_s": result.wall_s}


def _payload(run: Run, out_dir: Path) -> dict[str, Any]:
    return {
        "run_id": run.run_id,
        "surface": run.surface,
        "scenario": run.scenario.model_dump(mode="json"),
        "out_dir": str(out_dir),
    }


def _record(
    out_dir: Path, run: Run, episode: dict[str, Any], attempts: int | None, wall_s: float,
    reruns: int = 0,
) -> None:  # fmt: skip
    _write_json(
        out_dir / "runs" / f"{run.run_id}.json",
        {
            "episode": json_safe(episode),
            "attempts": attempts,
            "reruns_after_crash": reruns,
            "wall_s": wall_s,
        },
    )


def _done(out_dir: Path, run: Run) -> bool:
    marker = out_dir / "runs" / f"{run.run_id}.json"
    if not marker.is_file():
        return False
    try:
        status = json.loads(marker.read_text())["episode"]["status"]
    except (ValueError, KeyError):
        return False
    return bool(
        status == "ok"
        and (out_dir / "runs" / f"{run.run_id}.segments.parquet").is_file()
        and (out_dir / "histories" / f"{run.run_id}.parquet").is_file()
    )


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
    ctx = multiprocessing.get_context("spawn")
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

    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        in_flight: dict[Future[dict[str, Any]], Run] = {}
        broken = False
        try:
            while (queue or in_flight) and not broken:
                while queue and len(in_flight) < workers:
                    if queue[0].run_id in suspects and in_flight:
                        break  # a suspect runs alone
                    run = queue.pop(0)
                    attempts[run.run_id] += 1
                    in_flight[pool.submit(execute_run, _payload(run, out_dir))] = run
                    if run.run_id in suspects:
                        break
                done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in done:
                    run = in_flight.pop(fut)
                    err = fut.exception()
                    if err is None:
                        res = fut.result()
                        suspects.discard(run.run_id)
                        _record(out_dir, run, res["episode"], attempts[run.run_id],
                                res["wall_s"], reruns[run.run_id])  # fmt: skip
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
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)
    return failed


def _run_ray(
    runs: list[Run], out_dir: Path, max_attempts: int, address: str | None,
    tick: Callable[[], None],
) -> int:  # fmt: skip
    """Ray engine: the same tasks as remote functions; returns the number of failed runs."""
    import ray

    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(max_retries=max_attempts - 1, retry_exceptions=True)(execute_run)
        refs = {remote.remote(_payload(run, out_dir)): run for run in runs}
        failed = 0
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            run = refs[ready[0]]
            try:
                res = ray.get(ready[0])
            except Exception as err:  # RayTaskError wraps the run's own exception
                cause = getattr(err, "cause", None) or err
                _record(
                    out_dir, run, failed_episode(run.row(), _error_text(cause)), None, 0.0
                )  # fmt: skip  (Ray does not report its retries)
                failed += 1
            else:
                _record(out_dir, run, res["episode"], None, res["wall_s"])
            tick()
        return failed
    finally:
        if started:
            ray.shutdown()


# ------------------------------------------------------------------ the batch
def _assemble(out_dir: Path, runs: Iterable[Run]) -> None:
    episodes, segments, book = [], [], []
    for run in runs:
        rec = json.loads((out_dir / "runs" / f"{run.run_id}.json").read_text())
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
    _write_table(ep, out_dir / "episodes")
    if segments:
        seg = pd.concat(segments, ignore_index=True)
    else:
        from sbw_eval.metrics.segments import SEGMENT_COLUMNS

        seg = pd.DataFrame(columns=list(SEGMENT_COLUMNS))
    _write_table(seg, out_dir / "segments")
    bk = pd.DataFrame(book)
    atomic_write(out_dir / "runs.csv", lambda p: bk.to_csv(p, index=False))


def run_batch(
    sweep_path: str | Path,
    out_dir: str | Path,
    *,
    workers: int = 1,
    engine: str = "local",
    max_attempts: int = 2,
    ray_address: str | None = None,
    progress: bool = False,
) -> BatchSummary:
    """Run (or resume) a sweep into ``out_dir``.

    Parameters
    ----------
    sweep_path
        Sweep TOML file (:mod:`scenarios.sweep`).
    out_dir
        Output folder (created; an existing one is resumed).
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
    """
    if engine not in ENGINES:
        raise ParameterError("engine", f"must be one of {list(ENGINES)}, got {engine!r}")
    workers = positive_int("workers", workers, 1, 64)
    max_attempts = positive_int("max_attempts", max_attempts, 1, 10)
    _, runs = load_sweep(sweep_path)  # validates everything before anything is written
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigFileError(str(out), "output path exists and is not a folder")
    for sub in ("runs", "histories"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    _remove_stale(out)  # left by an interrupted batch
    _write_json(
        out / "sweep.json",
        [{**r.row(), "resolved": r.scenario.model_dump(mode="json")} for r in runs],
    )
    todo = [r for r in runs if not _done(out, r)]
    skipped = len(runs) - len(todo)

    def no_tick() -> None:
        return None

    if progress and todo:
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task(f"{len(todo)} runs", total=len(todo))

            def tick() -> None:
                bar.advance(task)

            failed = _dispatch(todo, out, engine, workers, max_attempts, ray_address, tick)
    else:
        failed = _dispatch(todo, out, engine, workers, max_attempts, ray_address, no_tick)
    _assemble(out, runs)
    _remove_stale(out)  # a worker killed mid-write leaves its temporary file
    return BatchSummary(out, len(runs), len(todo), skipped, failed)


def _remove_stale(out: Path) -> None:
    """Delete temporary files: their writers are gone (the pool has shut down)."""
    for stale in out.rglob(".*.tmp-*"):
        stale.unlink(missing_ok=True)


def _dispatch(
    todo: list[Run], out: Path, engine: str, workers: int, max_attempts: int,
    ray_address: str | None, tick: Callable[[], None],
) -> int:  # fmt: skip
    if not todo:
        return 0
    if engine == "ray":
        return _run_ray(todo, out, max_attempts, ray_address, tick)
    return _run_local(todo, out, workers, max_attempts, tick)
