"""Speed of each SUMO path: libsumo, a second env through TraCI, Sync/Dummy/Async vector envs.

Usage: ``PYTHONPATH=. python tools/sumo_paths.py`` prints one JSON line per path: wall and CPU
seconds (the ``sumo`` subprocesses included, as finished children) and decisions per CPU second.
"""

from __future__ import annotations

import json
import resource
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from envs.sumo_env import SbwSumoEnv

N = 1500
"""Decisions per path (30 s of driving at 50 Hz)."""


def cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def row(path: str, decisions: int, wall: float, cpu: float) -> dict[str, Any]:
    return {
        "path": path, "decisions": decisions, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "decisions_per_cpu_s": round(decisions / cpu),
    }  # fmt: skip


def single(env: SbwSumoEnv, path: str) -> dict[str, Any]:
    env.reset(seed=0)
    w, c = time.perf_counter(), cpu_s()
    for _ in range(N):
        _, _, term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
        if term or trunc:
            env.reset()
    env.close()
    return row(path, N, time.perf_counter() - w, cpu_s() - c)


def vector(make: Callable[[], Any], path: str) -> dict[str, Any]:
    vec = make()
    w, c = time.perf_counter(), cpu_s()
    for _ in range(N // 4):
        vec.step(np.zeros((4, 1), dtype=np.float32))
    vec.close()
    return row(path, 4 * (N // 4), time.perf_counter() - w, cpu_s() - c)


def main() -> None:
    warnings.filterwarnings("ignore")
    out = [single(SbwSumoEnv(vehicles=20, duration_s=60.0), "one env (libsumo)")]
    holder = SbwSumoEnv(vehicles=0)
    holder.reset(seed=0)  # takes libsumo: the next env goes through TraCI
    out.append(single(SbwSumoEnv(vehicles=20, duration_s=60.0), "second env (TraCI)"))
    holder.close()
    fns = [lambda: SbwSumoEnv(vehicles=20, duration_s=60.0) for _ in range(4)]

    def sync() -> Any:
        v = gym.vector.SyncVectorEnv(fns)
        v.reset(seed=0)
        return v

    def dummy() -> Any:
        from stable_baselines3.common.vec_env import DummyVecEnv

        v = DummyVecEnv(fns)
        v.seed(0)
        v.reset()
        return v

    def asynchronous() -> Any:
        v = gym.vector.AsyncVectorEnv(fns)
        v.reset(seed=0)
        return v

    out.append(vector(sync, "SyncVectorEnv x4 (1 libsumo + 3 TraCI)"))
    out.append(vector(dummy, "DummyVecEnv x4 (1 libsumo + 3 TraCI)"))
    out.append(vector(asynchronous, "AsyncVectorEnv x4 (libsumo in each worker)"))
    for r in out:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
