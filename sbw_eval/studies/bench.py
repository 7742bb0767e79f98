"""``sbw-eval bench``: speed figures of the stack, the environments and the batch, in one run.

Every figure that a claim rests on is a **CPU time** (thread or process CPU
time, ``time.thread_time_ns`` / ``resource.getrusage``), which a shared,
loaded machine disturbs far less than wall time; wall-time figures are
given beside them.  Ratios are taken within one invocation.

Kernel (this module, :func:`run_bench`):

* ``kernel_cpu_ns_per_sample``, ``kernel_wall_ns_per_sample``: the
  *serial* kernel (``run_sbw_serial``, what an environment calls) on one
  scenario, a 10 s weave, thread CPU time and wall time per 1 kHz sample:
  the best of ``repeats`` runs in each of ``processes`` fresh processes, the
  median over the processes (:func:`serial_kernel_by_process`; every
  process's figure in ``kernel_cpu_ns_per_sample_by_process``);
* ``compiled_rtf``: simulated seconds per wall second of the same run;
* ``batched_rtf``: the *parallel* kernel (``prange`` over scenarios on every
  core) over ``batch`` scenarios of 2 s, aggregate simulated seconds per
  wall second, and ``batched_cpu_ns_per_sample``: process CPU time (all
  threads) per sample of it;
* ``reference_rtf``: the Python/filterpy reference loop, and
  ``compiled_over_reference``.

Environments (:mod:`sbw_eval.studies.env_bench`): CPU time per driver
decision of ``sbw/Road-v0`` and ``sbw/Sumo-v0`` (10 vehicles), SUMO's own
share, the real-time factors and highway-env's traffic cost.

Batch (:func:`batch_bench`): ``smoke_workers_2_over_1``, the wall-time
speed-up of the smoke sweep with two workers over one (medians of batches
alternated in one process, :func:`smoke_walls_s`), and
``runner_rss_mb_per_sim_s``, the growth of a batch run's peak resident
memory per simulated second (30 s against 150 s runs), with the peak of a
3,600 s run (the longest a scenario may ask for) in ``runner_peak_rss_mb``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from sbw_eval.stack import kernel as K
from sbw_eval.stack.simulate import SbwConfig, model_arrays, run_reference
from sbw_eval.stack.update import gamma_tables
from sbw_eval.studies.road_estimate import study_config, weave_inputs

SMOKE_SWEEP = Path(__file__).resolve().parents[2] / "scenarios" / "sweeps" / "smoke.toml"
"""The sweep that ``smoke_workers_2_over_1`` runs."""

RSS_SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "catalogue" / "road_surface.toml"
"""The own-road scenario whose batch run ``runner_rss_mb_per_sim_s`` measures."""


def _kernel_arrays(cfg: SbwConfig, n: int, duration_s: float) -> K.KernelArrays:
    """The arrays of one kernel call: ``n`` copies of the weave, the output touched."""
    table = cfg.steering_table()
    inp = weave_inputs(35.0, 0.85, duration_s).array(cfg.sensor.sample_time_s)
    grid, a_full, b_full, scalars = model_arrays(table)
    row = cfg.config_row(table)
    g, ef, effd = gamma_tables(cfg.sensor, cfg.bounds)
    return K.KernelArrays(
        cfg=np.ascontiguousarray(np.repeat(row[None, :], n, axis=0)),
        inputs=np.ascontiguousarray(np.repeat(inp[None, :, :], n, axis=0)),
        state=np.zeros((n, K.N_KSTATE)), grid_kph=grid, a_table=a_full, b_table=b_full,
        model_scalars=scalars, gammas=g, ef=np.repeat(ef[None, :], n, axis=0),
        effd=np.repeat(effd[None, :], n, axis=0),
        out=np.ones((n, inp.shape[0], K.N_OUT)),  # touched: no page faults in the timing
    )  # fmt: skip


def _kernel_times(
    cfg: SbwConfig, n: int, duration_s: float, repeats: int, serial: bool
) -> tuple[float, float]:
    """Best ``(CPU ns, wall ns)`` per sample of one kernel call over ``n`` scenarios.

    The serial kernel is timed with the calling thread's CPU time; the
    parallel one with the process's (every OpenMP thread, spin-waits
    included).
    """
    arrays = _kernel_arrays(cfg, n, duration_s)
    run = K.run_sbw_serial if serial else K.run_sbw
    clock = time.thread_time_ns if serial else time.process_time_ns
    samples = n * arrays.inputs.shape[1]
    best_cpu = best_wall = np.inf
    for _ in range(repeats):
        arrays.init(np.zeros(n))
        c0, w0 = clock(), time.perf_counter_ns()
        run(*arrays)
        c1, w1 = clock(), time.perf_counter_ns()
        best_cpu = min(best_cpu, (c1 - c0) / samples)
        best_wall = min(best_wall, (w1 - w0) / samples)
    return float(best_cpu), float(best_wall)


def run_child_json(script: str, *args: str) -> Any:
    """Run ``python -c script args`` in a fresh process of this project; its last line as JSON.

    The child runs from the repository root with the project on its
    ``PYTHONPATH`` (whatever the caller's working folder), so it times the
    same code as the caller.
    """
    root = Path(__file__).resolve().parents[2]
    path = os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])
    done = subprocess.run(
        [sys.executable, "-c", script, *args], check=True, capture_output=True, text=True,
        env={**os.environ, "PYTHONPATH": path}, cwd=root,
    )  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


_KERNEL_CHILD = """
import json, sys
from sbw_eval.studies.bench import _kernel_times, study_config
cfg = study_config()
_kernel_times(cfg, 1, 0.01, 1, serial=True)
print(json.dumps(_kernel_times(cfg, 1, float(sys.argv[1]), int(sys.argv[2]), serial=True)))
"""


def serial_kernel_by_process(
    processes: int, duration_s: float, repeats: int
) -> list[tuple[float, float]]:
    """``(CPU ns, wall ns)`` per sample of the serial kernel, one pair per fresh process.

    Each process loads the compiled kernel and times ``repeats`` runs of
    one scenario (best of them, :func:`_kernel_times`).  The same machine
    code runs at two speeds from one process to the next: on this 2-core
    machine about one fresh process in six ran all its repeats (and its env
    steps) at 1.5–2× the usual time, on either core when pinned to one; the
    cause is per process and was not found.  A figure from one process is a
    draw from that spread; the median over several is the kernel's figure.
    """
    pairs = []
    for _ in range(processes):
        cpu, wall = run_child_json(_KERNEL_CHILD, f"{duration_s:g}", str(repeats))
        pairs.append((float(cpu), float(wall)))
    return pairs


def run_bench(
    batch: int = 256,
    duration_s: float = 10.0,
    reference_s: float = 2.0,
    repeats: int = 5,
    processes: int = 5,
) -> dict[str, Any]:
    """Measure the kernel entries of ``bench --json`` (see the module docstring)."""
    cfg = study_config()
    _kernel_times(cfg, 1, 0.01, 1, serial=True)  # compile (or load) both kernels
    _kernel_times(cfg, 2, 0.01, 1, serial=False)
    by_process = serial_kernel_by_process(processes, duration_s, repeats)
    cpu_ns = float(np.median([c for c, _ in by_process]))
    wall_ns = float(np.median([w for _, w in by_process]))
    batch_cpu_ns, batch_wall_ns = _kernel_times(cfg, batch, 2.0, 3, serial=False)
    sample_s = cfg.sensor.sample_time_s
    run_reference(cfg, weave_inputs(35.0, 0.85, 0.2))  # warm the cached passivity tables
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        run_reference(cfg, weave_inputs(35.0, 0.85, reference_s))
        best = min(best, time.perf_counter() - start)
    reference = reference_s / best
    compiled = sample_s / (wall_ns * 1e-9)
    return {
        "kernel_cpu_ns_per_sample": cpu_ns,
        "kernel_wall_ns_per_sample": wall_ns,
        "kernel_cpu_ns_per_sample_by_process": [c for c, _ in by_process],
        "reference_rtf": reference,
        "compiled_rtf": compiled,
        "batched_rtf": sample_s / (batch_wall_ns * 1e-9),
        "batched_cpu_ns_per_sample": batch_cpu_ns,
        "batch": batch,
        "compiled_over_reference": compiled / reference,
    }


# ------------------------------------------------------------------ batch figures
def _smoke_wall_s(workers: int, root: Path) -> float:
    from sbw_eval.batch.engine import run_batch

    out = Path(tempfile.mkdtemp(prefix=f"smoke{workers}_", dir=root))
    start = time.perf_counter()
    summary = run_batch(SMOKE_SWEEP, out, workers=workers)
    wall = time.perf_counter() - start
    if summary.failed:
        from sbw_eval.errors import SimulationError

        raise SimulationError(f"{summary.failed} smoke runs failed in the benchmark ({out})")
    return wall


_RSS_CHILD = """
import json, sys
from pathlib import Path
from envs.road_geometry import RoadSpec
from sbw_eval.batch.engine import execute_run
from scenarios.schema import load_scenario, scenario_from_dict
from scenarios.sweep import substitute
duration_s = float(sys.argv[2])
scenario = substitute(load_scenario(sys.argv[1]), surface="dry", duration_s=duration_s)
data = scenario.model_dump(mode="json")
need_m = duration_s * scenario.speed.start_kph / 3.6 + 100.0
data["sections"] = [{"length_m": length, "curvature_1pm": curv}
                    for length, curv in RoadSpec().repeated(need_m).sections]
out = Path(sys.argv[3])
for sub in ("histories", "runs", ".sbw-batch/tmp"):
    (out / sub).mkdir(parents=True, exist_ok=True)
payload = {"run_id": "rss", "surface": "dry", "out_dir": str(out),
           "scenario": scenario_from_dict(data).model_dump(mode="json")}
done = execute_run(payload)
# VmHWM: this process's own peak (ru_maxrss would carry the forking parent's over exec)
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(json.dumps({"maxrss_kb": int(hwm.split()[1]), "duration_s": done["episode"]["duration_s"]}))
"""


def run_peak_rss_mb(duration_s: float, scenario: Path = RSS_SCENARIO) -> float:
    """Peak resident memory [MB] of a process that runs one scenario as a batch worker does.

    The process imports, drives ``scenario`` (an own-road scenario, its road
    the default plan repeated to the length needed) for ``duration_s`` on a
    dry road, scores it and writes its tables
    (:func:`sbw_eval.batch.task.execute_run`); its peak resident set
    (``VmHWM`` of ``/proc/self/status``: ``ru_maxrss`` of a process started
    from a big parent keeps the parent's peak) is returned.  Raises
    :class:`~sbw_eval.errors.SimulationError` when the episode ended before
    ``duration_s``.
    """
    with tempfile.TemporaryDirectory(prefix="sbw_rss_") as tmp:
        result = run_child_json(_RSS_CHILD, str(scenario), f"{duration_s:g}", tmp)
    if result["duration_s"] < duration_s - 0.1:
        from sbw_eval.errors import SimulationError

        raise SimulationError(f"the memory run ended at {result['duration_s']:.1f} s")
    return float(result["maxrss_kb"]) / 1024.0


def smoke_walls_s(root: Path, repeats: int = 3) -> dict[int, list[float]]:
    """Wall times [s] of the smoke sweep with one and with two workers, alternated.

    The batches run in this process in the order 1, 2, 2, 1, 1, 2, … (each
    pair the reverse of the one before), so that a slow spell of a shared
    machine, or what the first batch of a process loads once, weighs on both
    worker counts alike.

    Parameters
    ----------
    root
        Folder for the batch folders (one per batch).
    repeats
        Batches per worker count.
    """
    walls: dict[int, list[float]] = {1: [], 2: []}
    for i in range(repeats):
        for workers in (1, 2) if i % 2 == 0 else (2, 1):
            walls[workers].append(_smoke_wall_s(workers, root))
    return walls


def batch_bench(
    short_s: float = 30.0, long_s: float = 150.0, hour_s: float = 3600.0, repeats: int = 3
) -> dict[str, Any]:
    """The batch entries of ``bench --json``.

    Parameters
    ----------
    short_s, long_s
        Simulated durations of the two runs whose peak memory gives the
        growth per simulated second [s].
    hour_s
        Simulated duration of the long run whose peak memory is reported
        beside them [s] (the runner's longest allowed episode by default).
    repeats
        Smoke batches per worker count (:func:`smoke_walls_s`); the figures
        are the medians.
    """
    with tempfile.TemporaryDirectory(prefix="sbw_bench_") as tmp:
        walls = smoke_walls_s(Path(tmp), repeats)
    one, two = float(np.median(walls[1])), float(np.median(walls[2]))
    rss_short = run_peak_rss_mb(short_s)
    rss_long = run_peak_rss_mb(long_s)
    rss_hour = run_peak_rss_mb(hour_s)
    return {
        "smoke_wall_s_1_worker": one,
        "smoke_wall_s_2_workers": two,
        "smoke_workers_2_over_1": one / two,
        "smoke_walls_s": {f"{n}_worker{'s' if n > 1 else ''}": w for n, w in walls.items()},
        "runner_peak_rss_mb": {
            f"{short_s:g}": rss_short,
            f"{long_s:g}": rss_long,
            f"{hour_s:g}": rss_hour,
        },
        "runner_rss_mb_per_sim_s": (rss_long - rss_short) / (long_s - short_s),
    }
