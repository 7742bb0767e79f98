"""Environment figures of ``sbw-eval bench``: simulated seconds per wall second.

All measured in one run, after a warm-up episode that compiles the kernel:

* ``road_env_rtf``: ``sbw/Road-v0`` driven by the model-based driver;
* ``highway_env_rtf``: ``sbw/Highway-v0`` (1 kHz SBW stack inside, 20 other
  vehicles, traffic at 15 Hz, decisions at 50 Hz) with a zero action, the
  ego at the wrapped env's own start and target speed (the same scene as
  stock);
* ``highway_stock_rtf``: stock ``highway-v0`` with the same 20 vehicles, lanes
  and 15 Hz simulation frequency, deciding at 15 Hz (``policy_frequency``
  15: an observation per simulation step, the slowest decision rate that
  can steer a car) with the IDLE action;
* ``highway_over_stock``: the ratio of the two;
* ``highway_stock_1hz_rtf``: stock at its default 1 Hz decisions (one
  observation per simulated second: its cheapest, non-steering use), and
  ``highway_over_stock_1hz``, for the full picture;
* ``sumo_env_rtf``: ``sbw/Sumo-v0`` with 50 SUMO vehicles (see
  :func:`sumo_env_rtf`).

Episodes that end early (a stock collision) are reset and the clock goes on;
each figure is the best of ``repeats`` runs, since the machine is shared.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from drivers.base import to_action
from drivers.preview import PreviewDriver
from envs.highway import HIGHWAY_CONFIG, SbwHighwayEnv
from envs.road_env import SbwRoadEnv
from sbw_eval.errors import SimulationError
from sbw_eval.validation import in_range

BENCH_VEHICLES = 20
"""Other vehicles in the highway benchmarks."""


def _rtf(episode: Callable[[float], float], sim_s: float, repeats: int) -> float:
    episode(min(sim_s, 2.0))  # warm-up (compilation, caches)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        done_s = episode(sim_s)
        best = min(best, (time.perf_counter() - start) / done_s)
    return float(1.0 / best)


def road_env_rtf(sim_s: float = 20.0, repeats: int = 3) -> float:
    """``sbw/Road-v0`` with the model-based driver."""
    env = SbwRoadEnv(duration_s=sim_s)

    def episode(t_s: float) -> float:
        obs, info = env.reset(seed=0)
        driver = PreviewDriver(decision_dt_s=env.dt_s)
        done = False
        while not done and info["time_s"] < t_s - 1e-9:
            obs, _, term, trunc, info = env.step(
                to_action(driver.act(obs, info), env.max_torque_nm)
            )
            done = term or trunc
        return float(info["time_s"])

    return _rtf(episode, sim_s, repeats)


def highway_env_rtf(sim_s: float = 20.0, repeats: int = 3) -> float:
    """``sbw/Highway-v0`` with 20 vehicles, traffic at 15 Hz, a zero action."""
    env = SbwHighwayEnv(vehicles=BENCH_VEHICLES, surfaces=(), duration_s=3600.0, speed_kph=None)
    zero = np.zeros(1, dtype=np.float32)

    def episode(t_s: float) -> float:
        env.reset(seed=0)
        done_s = 0.0
        steps = 0
        while done_s < t_s - 1e-9:
            _, _, term, trunc, _ = env.step(zero)
            steps += 1
            done_s = steps * env.dt_s
            if term or trunc:
                env.reset(seed=steps)
        return done_s

    return _rtf(episode, sim_s, repeats)


def highway_stock_rtf(sim_s: float = 20.0, repeats: int = 3, policy_hz: int = 15) -> float:
    """Stock ``highway-v0``: same vehicles, lanes and 15 Hz simulation, IDLE actions."""
    cfg = dict(HIGHWAY_CONFIG)
    cfg.update(
        vehicles_count=BENCH_VEHICLES,
        simulation_frequency=15,
        policy_frequency=policy_hz,
        duration=3600,
    )
    env: Any = gym.make("highway-v0", config=cfg)
    idle = env.unwrapped.action_type.actions_indexes["IDLE"]
    period_s = 1.0 / policy_hz

    def episode(t_s: float) -> float:
        env.reset(seed=0)
        done_s = 0.0
        while done_s < t_s - 1e-9:
            _, _, term, trunc, _ = env.step(idle)
            done_s += period_s
            if term or trunc:
                env.reset(seed=round(done_s))
        return done_s

    return _rtf(episode, sim_s, repeats)


def env_bench(repeats: int = 3, sumo: bool = True, sim_s: float = 20.0) -> dict[str, Any]:
    """The environment entries of ``bench --json``.

    Parameters
    ----------
    repeats
        Timed runs per figure (the best is kept).
    sumo
        Whether to measure ``sbw/Sumo-v0`` (it needs this process's one
        libsumo simulation).
    sim_s
        Simulated time per timed run [s].
    """
    ours = highway_env_rtf(sim_s, repeats)
    stock = highway_stock_rtf(sim_s, repeats)
    stock_1hz = highway_stock_rtf(sim_s, repeats, policy_hz=1)
    result: dict[str, Any] = {
        "road_env_rtf": road_env_rtf(sim_s, repeats),
        "highway_env_rtf": ours,
        "highway_stock_rtf": stock,
        "highway_over_stock": ours / stock,
        "highway_stock_1hz_rtf": stock_1hz,
        "highway_over_stock_1hz": ours / stock_1hz,
        "highway_vehicles": BENCH_VEHICLES,
    }
    if sumo:
        result["sumo_env_rtf"] = sumo_env_rtf(duration_s=sim_s)
    return result


def sumo_env_rtf(duration_s: float = 20.0, vehicles: int = 50) -> float:
    """Simulated seconds per wall second of ``sbw/Sumo-v0`` with the model-based driver.

    Drives the default network at 80 km/h among ``vehicles`` SUMO cars; the
    first second (start-up, compiled-kernel loading) is not timed.  Needs
    the process's libsumo free (no other ``SbwSumoEnv`` running).

    Parameters
    ----------
    duration_s
        Simulated time that is timed [s], 1 … 100 (the default route lasts ~125 s).
    vehicles
        SUMO traffic vehicles.
    """
    from drivers.catalogue import make_driver
    from envs.sumo_env import SbwSumoEnv

    d = in_range("duration_s", duration_s, 1.0, 100.0)
    env = SbwSumoEnv(vehicles=vehicles, duration_s=d + 2.0)
    try:
        driver = make_driver("model-based", env.dt_s)
        obs, info = env.reset(seed=0)
        driver.reset(0)
        warm = round(1.0 / env.dt_s)
        steps = round(d / env.dt_s)
        t0 = 0.0
        for k in range(warm + steps):
            if k == warm:
                t0 = time.perf_counter()
            obs, _, term, trunc, info = env.step(
                to_action(driver.act(obs, info), env.max_torque_nm)
            )
            if term or trunc:
                raise SimulationError(
                    f"the benchmark episode ended early at {info['time_s']:.2f} s"
                )
        return d / (time.perf_counter() - t0)
    finally:
        env.close()


# --------------------------------------------------------------------------- CPU time
def _drive_cpu(env: Any, driver: Any, steps: int, warm: int, seed: int = 0) -> tuple[float, float]:
    """``(CPU ns, wall ns)`` per ``env.step`` over ``steps`` decisions after ``warm``.

    Only the env's ``step`` is timed (thread CPU time), not the driver;
    an episode that ends is reset and the clock goes on.
    """
    obs, info = env.reset(seed=seed)
    driver.reset(seed)
    cpu = wall = 0
    for k in range(warm + steps):
        action = to_action(driver.act(obs, info), env.max_torque_nm)
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        obs, _, term, trunc, info = env.step(action)
        c1, w1 = time.thread_time_ns(), time.perf_counter_ns()
        if k >= warm:
            cpu += c1 - c0
            wall += w1 - w0
        if term or trunc:
            obs, info = env.reset(seed=seed + k + 1)
            driver.reset(seed + k + 1)
    return cpu / steps, wall / steps


def road_env_cpu_us(sim_s: float = 20.0, repeats: int = 3) -> tuple[float, float]:
    """``sbw/Road-v0`` with the model-based driver: best ``(CPU µs, wall µs)`` per decision."""
    from drivers.catalogue import make_driver

    env = SbwRoadEnv(duration_s=3600.0)
    driver = make_driver("model-based", env.dt_s)
    steps = round(sim_s / env.dt_s)
    best = (np.inf, np.inf)
    for _ in range(repeats):
        cpu, wall = _drive_cpu(env, driver, steps, warm=50)
        best = (min(best[0], cpu), min(best[1], wall))
    return best[0] / 1e3, best[1] / 1e3


def sumo_env_cpu(vehicles: int = 10, sim_s: float = 20.0, repeats: int = 3) -> dict[str, float]:
    """``sbw/Sumo-v0`` CPU time per decision, and libsumo alone on the same network and traffic.

    The env is driven by the model-based driver on the default network
    among ``vehicles`` SUMO cars (thread CPU time of ``step``, libsumo runs
    in this thread).  Then, for the same seed, the ego is removed after the
    reset and only ``libsumo.simulationStep`` runs, as many traffic steps
    as the env made, timed the same way: SUMO's own cost for that traffic.
    Needs the process's libsumo free.

    Returns
    -------
    dict
        ``cpu_us`` and ``wall_us`` per decision (best of ``repeats``),
        ``libsumo_cpu_us`` per decision's share of SUMO steps, and their ratio
        ``over_libsumo``.
    """
    from drivers.catalogue import make_driver
    from envs.sumo_env import EGO_ID, SbwSumoEnv, _libsumo

    duration = sim_s + 3.0
    env = SbwSumoEnv(vehicles=vehicles, duration_s=duration)
    try:
        driver = make_driver("model-based", env.dt_s)
        steps = round(sim_s / env.dt_s)
        best_cpu = best_wall = best_sumo = np.inf
        for _ in range(repeats):
            cpu, wall = _drive_cpu(env, driver, steps, warm=50)
            best_cpu, best_wall = min(best_cpu, cpu), min(best_wall, wall)
        libsumo = _libsumo()
        ticks = max(1, round(steps * env.dt_s / env.traffic_step_s))
        for _ in range(repeats):
            env.reset(seed=0)
            libsumo.vehicle.remove(EGO_ID)
            libsumo.simulationStep()
            for _ in range(round(1.0 / env.traffic_step_s)):  # as the env's warm-up
                libsumo.simulationStep()
            c0 = time.thread_time_ns()
            for _ in range(ticks):
                libsumo.simulationStep()
            best_sumo = min(best_sumo, (time.thread_time_ns() - c0) / steps)
    finally:
        env.close()
    return {
        "cpu_us": best_cpu / 1e3,
        "wall_us": best_wall / 1e3,
        "libsumo_cpu_us": best_sumo / 1e3,
        "over_libsumo": best_cpu / best_sumo,
    }


def highway_traffic_cpu_ms(vehicles: int, ticks: int = 60, repeats: int = 3) -> float:
    """Stock ``highway-v0`` CPU time per 15 Hz tick with ``vehicles`` others, IDLE actions [ms].

    highway-env's own traffic and observation, with no SBW car: the cost an
    ``sbw/Highway-v0`` run pays per traffic tick on top of the ego.
    """
    cfg = dict(HIGHWAY_CONFIG)
    cfg.update(vehicles_count=vehicles, simulation_frequency=15, policy_frequency=15, duration=3600)
    env: Any = gym.make("highway-v0", config=cfg)
    idle = env.unwrapped.action_type.actions_indexes["IDLE"]
    env.reset(seed=0)
    for _ in range(10):  # warm-up (first calls, caches)
        env.step(idle)
    best = np.inf
    for r in range(repeats):
        env.reset(seed=r)
        cpu = 0
        done = 0
        while done < ticks:
            c0 = time.thread_time_ns()
            _, _, term, trunc, _ = env.step(idle)
            cpu += time.thread_time_ns() - c0
            done += 1
            if term or trunc:
                env.reset(seed=r + done)
        best = min(best, cpu / ticks)
    env.close()
    return float(best / 1e6)


_DECISION_CHILD = """
import json, sys
from sbw_eval.studies.env_bench import decision_cpu_figures
print(json.dumps(decision_cpu_figures(sys.argv[1] == "1", int(sys.argv[2]), float(sys.argv[3]))))
"""


def decision_cpu_figures(sumo: bool, repeats: int, sim_s: float) -> dict[str, float]:
    """CPU and wall µs per decision of ``sbw/Road-v0`` and (``sumo``) ``sbw/Sumo-v0`` here."""
    road_cpu, road_wall = road_env_cpu_us(sim_s=sim_s, repeats=repeats)
    result = {"road_env_cpu_us_per_decision": road_cpu, "road_env_wall_us_per_decision": road_wall}
    if sumo:
        s = sumo_env_cpu(vehicles=10, sim_s=sim_s, repeats=repeats)
        result.update(
            sumo_env_cpu_us_per_decision=s["cpu_us"],
            sumo_env_wall_us_per_decision=s["wall_us"],
            sumo_libsumo_cpu_us_per_decision=s["libsumo_cpu_us"],
            sumo_over_libsumo=s["over_libsumo"],
        )
    return result


def decision_cpu_by_process(
    processes: int, sumo: bool, repeats: int, sim_s: float
) -> list[dict[str, float]]:
    """:func:`decision_cpu_figures` in ``processes`` fresh processes, one dict each.

    Like the serial kernel (:func:`sbw_eval.studies.bench.serial_kernel_by_process`),
    the envs run at one of two speeds depending on the process they run in;
    the bench reports the median over processes.
    """
    from sbw_eval.studies.bench import run_child_json

    args = ["1" if sumo else "0", str(repeats), f"{sim_s:g}"]
    return [run_child_json(_DECISION_CHILD, *args) for _ in range(processes)]


def env_cpu_bench(
    sumo: bool = True, repeats: int = 3, sim_s: float = 20.0, processes: int = 5
) -> dict[str, Any]:
    """The CPU-time environment entries of ``bench --json``.

    ``road_env_cpu_us_per_decision`` (and ``_wall_``), ``sumo_env_cpu_us_per_decision``
    (10 vehicles, and ``_wall_``), ``sumo_libsumo_cpu_us_per_decision`` and
    ``sumo_over_libsumo``: each the median over ``processes`` fresh processes
    (:func:`decision_cpu_by_process`; the per-process CPU figures in
    ``road_env_cpu_us_by_process`` and ``sumo_env_cpu_us_by_process``), each
    process's figure the best of ``repeats`` runs; and
    ``highway_stock_cpu_ms_per_tick`` at 10, 20 and 50 vehicles, in this process.

    Parameters
    ----------
    sumo
        Whether to measure ``sbw/Sumo-v0`` (it needs libsumo).
    repeats
        Timed runs per figure and process (the best is kept).
    sim_s
        Simulated time per timed run [s] (highway-env: ``3 sim_s`` ticks).
    processes
        Fresh processes the per-decision figures are measured in, >= 1.
    """
    runs = decision_cpu_by_process(processes, sumo, repeats, sim_s)
    result: dict[str, Any] = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    result["road_env_cpu_us_by_process"] = [r["road_env_cpu_us_per_decision"] for r in runs]
    if sumo:
        result["sumo_env_cpu_us_by_process"] = [r["sumo_env_cpu_us_per_decision"] for r in runs]
    ticks = max(1, round(3 * sim_s))
    result["highway_stock_cpu_ms_per_tick"] = {
        str(n): highway_traffic_cpu_ms(n, ticks=ticks, repeats=repeats) for n in (10, 20, 50)
    }
    return result
