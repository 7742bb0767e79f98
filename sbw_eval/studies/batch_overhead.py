"""The batch engines' cost per run for short runs (``sbw-eval bench``'s batch overhead figures).

Runs of one simulated second on the own road (``road_surface`` on a dry
road, one seed each), so that what is measured is what the engine does per
run — build the scenario, reset the env (built once per worker for runs
that differ only in their seed, as these do: :func:`sbw_eval.batch.runner.env_for`),
drive 50 decisions, score the segments, write the segment table and the
history (two parquet files, each ``fsync``-ed and renamed) and the run
record — rather than the simulation.

* ``batch_overhead_cpu_ms_per_run``: process CPU time per run of that
  work as a local-engine worker does it (:func:`sbw_eval.batch.task.execute_run`
  and the record), after one warm-up run, in a fresh process; the median
  over ``processes`` processes (:func:`worker_cpu_ms_per_run`);
* ``batch_overhead_drive_cpu_ms_per_run`` and ``…_engine_cpu_ms_per_run``:
  that total split, process by process, into the decision loop (the
  driver's decisions and the env's steps: the simulation, not overhead;
  :attr:`sbw_eval.batch.runner.RunResult.drive_cpu_s`) and everything else
  (build the scenario and env, reset, score, write, record: the engine's
  overhead); each the median over the processes (so the two medians add up
  to the total's only roughly; per process they add up exactly);
* ``batch_{local,ray}_cpu_ms_per_run`` and ``…_wall_ms_per_run``: a whole
  batch of ``large`` runs against one of ``small`` runs (the difference
  over the difference in runs, after a warm-up batch, the Ray cluster shared
  by the three: start-up cancels), CPU time of the batch process and of every
  process under it (sampled from ``/proc`` while it runs), and wall time
  (:func:`engine_ms_per_run`).
"""

from __future__ import annotations

import contextlib
import os
import resource
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROAD_SCENARIO = (
    Path(__file__).resolve().parents[2] / "scenarios" / "catalogue" / "road_surface.toml"
)
"""The own-road scenario of the short runs."""

SAMPLE_PERIOD_S = 0.1
"""How often the CPU time of a batch's processes is read from ``/proc`` [s]."""


def one_second_sweep(folder: Path, runs: int) -> Path:
    """Write a sweep of ``runs`` one-second own-road runs (seeds 0 …) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    sweep = folder / f"short_{runs}.toml"
    sweep.write_text(
        f'name = "short_{runs}"\nscenarios = ["{ROAD_SCENARIO}"]\nsurfaces = ["dry"]\n'
        f"seeds = {list(range(runs))}\nduration_s = 1.0\n",
        encoding="utf-8",
    )
    return sweep


_WORKER_CHILD = """
import json, sys, tempfile, time
from pathlib import Path
from sbw_eval.batch.records import write_record
from sbw_eval.batch.task import execute_run, payload
from sbw_eval.studies.batch_overhead import one_second_sweep
from scenarios.sweep import load_sweep
root = Path(tempfile.mkdtemp(prefix="sbw_overhead_"))
_, runs = load_sweep(one_second_sweep(root, int(sys.argv[1])))
out = root / "out"
for sub in ("runs", "histories", ".sbw-batch/tmp"):
    (out / sub).mkdir(parents=True, exist_ok=True)
def one(run):
    res = execute_run(payload(run, out))
    write_record(out, run, res["episode"], 1, res["wall_s"], files=res["files"])
    return res["drive_cpu_s"]
one(runs[0])  # imports, compiled code, first-call caches
drive = 0.0
c0, w0 = time.process_time(), time.perf_counter()
for run in runs[1:]:
    drive += one(run)
c1, w1 = time.process_time(), time.perf_counter()
n = len(runs) - 1
print(json.dumps({"cpu_ms": (c1 - c0) / n * 1e3, "wall_ms": (w1 - w0) / n * 1e3,
                  "drive_cpu_ms": drive / n * 1e3}))
"""


def worker_cpu_ms_per_run(processes: int = 3, runs: int = 41) -> dict[str, Any]:
    """CPU and wall time [ms] per one-second run of a worker's work, medians over fresh processes.

    Parameters
    ----------
    processes
        Fresh processes, each running ``runs`` runs (the first a warm-up).
    runs
        Runs per process, ≥ 2.
    """
    from sbw_eval.studies.bench import run_child_json

    figures = [run_child_json(_WORKER_CHILD, str(runs)) for _ in range(processes)]
    for f in figures:
        f["engine_cpu_ms"] = f["cpu_ms"] - f["drive_cpu_ms"]
    return {
        "batch_overhead_cpu_ms_per_run": float(np.median([f["cpu_ms"] for f in figures])),
        "batch_overhead_wall_ms_per_run": float(np.median([f["wall_ms"] for f in figures])),
        "batch_overhead_cpu_ms_per_run_by_process": [f["cpu_ms"] for f in figures],
        # the split of each process's total: drive + engine = total, process by process
        "batch_overhead_drive_cpu_ms_per_run": float(
            np.median([f["drive_cpu_ms"] for f in figures])
        ),
        "batch_overhead_engine_cpu_ms_per_run": float(
            np.median([f["engine_cpu_ms"] for f in figures])
        ),
        "batch_overhead_engine_cpu_ms_per_run_by_process": [f["engine_cpu_ms"] for f in figures],
    }


def _proc_cpu_s(pid: int) -> float | None:
    """User + system CPU time [s] of process ``pid`` so far (``None``: gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(work: Callable[[], Any]) -> tuple[float, float]:
    """CPU time [s] of this process and every process under it while ``work()`` runs; wall [s].

    The descendants are read from ``/proc`` every :data:`SAMPLE_PERIOD_S`;
    a process's last reading counts (what it spends in its last period
    before it ends is missed).
    """
    from sbw_eval.batch.engine import descendants

    seen: dict[int, float] = {}
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(SAMPLE_PERIOD_S):
            for pid in descendants(os.getpid()):
                cpu = _proc_cpu_s(pid)
                if cpu is not None:
                    seen[pid] = max(cpu, seen.get(pid, 0.0))

    before = seen.copy()
    for pid in descendants(os.getpid()):  # e.g. a fork server of an earlier batch
        cpu = _proc_cpu_s(pid)
        if cpu is not None:
            before[pid] = cpu
    own = resource.getrusage(resource.RUSAGE_SELF)
    thread = threading.Thread(target=sample, daemon=True)
    start = time.perf_counter()
    thread.start()
    try:
        work()
    finally:
        stop.set()
        thread.join()
    wall = time.perf_counter() - start
    end = resource.getrusage(resource.RUSAGE_SELF)
    mine = (end.ru_utime - own.ru_utime) + (end.ru_stime - own.ru_stime)
    others = sum(cpu - before.get(pid, 0.0) for pid, cpu in seen.items())
    return mine + others, wall


def engine_ms_per_run(engine: str, small: int = 4, large: int = 24) -> dict[str, float]:
    """CPU and wall time [ms] per one-second run of a whole batch on ``engine`` (one worker).

    A first batch of ``small`` runs warms up what a process starts once (the
    fork server, or the Ray cluster, which the later batches share); then a
    batch of ``small`` and one of ``large`` runs are measured.

    Parameters
    ----------
    engine
        ``"local"`` or ``"ray"``.
    small, large
        Runs of the two batches whose difference is taken.
    """
    from sbw_eval.batch.engine import run_batch

    with tempfile.TemporaryDirectory(prefix="sbw_engine_") as tmp, _cluster(engine):
        root = Path(tmp)
        figures = {}
        for label, runs in (("warm", small), ("small", small), ("large", large)):
            sweep, out = one_second_sweep(root / label, runs), root / label / "out"

            def batch(sweep: Path = sweep, out: Path = out) -> None:
                run_batch(sweep, out, workers=1, engine=engine)

            figures[label] = tree_cpu_s(batch)
    (cpu_s, wall_s), (cpu_l, wall_l) = figures["small"], figures["large"]
    return {
        f"batch_{engine}_cpu_ms_per_run": (cpu_l - cpu_s) / (large - small) * 1e3,
        f"batch_{engine}_wall_ms_per_run": (wall_l - wall_s) / (large - small) * 1e3,
    }


@contextlib.contextmanager
def _cluster(engine: str) -> Iterator[None]:
    """For ``"ray"``: the engine's own local cluster, shared by the batches measured."""
    if engine != "ray":
        yield
        return
    import ray

    from sbw_eval.batch.ray_engine import start_local_cluster, start_ray_reaper

    start_local_cluster()
    start_ray_reaper()
    try:
        yield
    finally:
        ray.shutdown()


def overhead_bench(ray: bool = True) -> dict[str, Any]:
    """The batch overhead entries of ``bench --json`` (the module docstring)."""
    result: dict[str, Any] = worker_cpu_ms_per_run()
    result.update(engine_ms_per_run("local"))
    if ray:
        result.update(engine_ms_per_run("ray"))
    return result
