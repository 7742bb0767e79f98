"""Short reference episodes of the three environments, recorded value by value.

``record_*`` drive an env with a fixed action sequence and return every
observation, reward, flag and ``info`` entry of every step.  The JSON file
``data/env_golden.json`` holds what the code gave when the per-decision work
moved into compiled code (regenerated twice since: when the margins' (6.4)
sums stopped going through BLAS, one ulp of ``margin_5_35``; when the road
estimator's stick band (4.12s) began to leave a stuck rack's samples out,
when its tyre states (4.12t) came in, and when the stick band became one
velocity quantum, the lag alignment (4.12l) came in, the truth's rows left a
stuck rack out and passed the pre-filter and ``K̄_r`` was recalibrated on
that truth, each of which moves every estimator-fed value); floats are
stored with ``repr``, which round-trips exactly.  ``test_env_golden.py``
compares the episodes with it within the tolerance of :mod:`tests.recorded`
and checks that two runs on one machine are bit for bit the same.
Regenerate it only for a deliberate change of the numbers:
``python -m tests.envs.golden`` from the repository root.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN_FILE = Path(__file__).with_name("data") / "env_golden.json"


def _action(k: int) -> np.ndarray:
    return np.array([0.04 * math.sin(0.07 * k) + 0.02 * math.cos(0.31 * k)], dtype=np.float32)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def _episode(env: Any, steps: int, seed: int) -> dict[str, Any]:
    """Every value of an episode but the ``info`` keys a wrapper passes through.

    The highway wrapper hands the wrapped highway-env env's own ``info``
    keys on (``speed``, ``action``, ``rewards``); the recording predates
    that and holds the SBW keys only, so those are left out here (they are
    checked against the wrapped env in ``test_highway_conformance.py``).
    """
    obs, info = env.reset(seed=seed)

    def keep(info: dict[str, Any]) -> dict[str, Any]:
        drop = getattr(env, "passed_through_info_keys", ())
        return {k: _plain(v) for k, v in info.items() if k not in drop}

    rec: dict[str, Any] = {"obs": [obs.tolist()], "info": [keep(info)]}
    rec["reward"], rec["terminated"], rec["truncated"] = [], [], []
    for k in range(steps):
        obs, reward, term, trunc, info = env.step(_action(k))
        assert obs.dtype == np.float32
        rec["obs"].append(obs.tolist())
        rec["info"].append(keep(info))
        rec["reward"].append(float(reward))
        rec["terminated"].append(bool(term))
        rec["truncated"].append(bool(trunc))
        if term or trunc:
            break
    return rec


def record_road() -> dict[str, Any]:
    """``sbw/Road-v0`` over gravel, a curb, ice and a speed profile (2 s each)."""
    from envs.road_env import SbwRoadEnv
    from envs.road_geometry import RoadSpec

    spec = RoadSpec(
        sections=((60.0, 0.0), (200.0, 1 / 150), (300.0, 0.0)),
        segments=((20.0, "dry"), (15.0, "gravel"), (10.0, "curb"), (12.0, "dry"),
                  (30.0, "ice"), (400.0, "wet")),
    )  # fmt: skip
    env = SbwRoadEnv(road=spec, speed_profile_kph=((0.0, 60.0), (1.0, 90.0), (3.0, 70.0)),
                     duration_s=30.0)  # fmt: skip
    const = SbwRoadEnv(road=spec, speed_kph=72.0, duration_s=30.0)
    return {"profile": _episode(env, 200, 3), "constant": _episode(const, 150, 4)}


def record_highway() -> dict[str, Any]:
    """``sbw/Highway-v0`` with 10 vehicles and its default friction patches, 1.5 s."""
    from envs.highway import SbwHighwayEnv

    env = SbwHighwayEnv(vehicles=10, duration_s=30.0)
    return {"highway": _episode(env, 75, 5)}


def record_sumo() -> dict[str, Any]:
    """``sbw/Sumo-v0`` with 10 SUMO vehicles, 2 s."""
    from envs.sumo_env import SbwSumoEnv

    env = SbwSumoEnv(vehicles=10, duration_s=30.0)
    try:
        return {"sumo": _episode(env, 100, 6)}
    finally:
        env.close()


def record_all() -> dict[str, Any]:
    """Every reference episode."""
    return {**record_road(), **record_highway(), **record_sumo()}


if __name__ == "__main__":
    GOLDEN_FILE.write_text(json.dumps(record_all()))
    print(f"wrote {GOLDEN_FILE}")
