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
