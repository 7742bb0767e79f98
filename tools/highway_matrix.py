"""The wrapper matrix: every highway-env scenario with lanes, model-based driver, N seconds.

Usage: ``PYTHONPATH=. python tools/highway_matrix.py 60 [env-id,env-id,...]`` prints one JSON
line per env: simulated time, end reason, max |offset|, the largest step of ``s_m`` between
two decisions and the CPU seconds it took.
"""

from __future__ import annotations

import json
import sys
import time
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers the ids)

from drivers.base import to_action
from drivers.preview import PreviewDriver
from envs.highway import SteerByWire

LANE_ENVS = (
    "highway-v0", "highway-fast-v0", "merge-v0", "roundabout-v0", "racetrack-v0",
    "intersection-v0", "two-way-v0", "exit-v0", "u-turn-v0", "lane-keeping-v0",
)  # fmt: skip


def run(env_id: str, duration_s: float) -> dict[str, object]:
    start = time.process_time()
    # the env's own time limit raised to the run's (the wrapper keeps the env's config)
    env = SteerByWire(gym.make(env_id, config={"duration": duration_s}), duration_s=duration_s)
    obs, info = env.reset(seed=0)
    driver = PreviewDriver(decision_dt_s=env.dt_s)
    driver.reset(0)
    worst = jump = 0.0
    prev = info["s_m"]
    term = trunc = False
    while not (term or trunc):
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        worst = max(worst, abs(info["lateral_offset_m"]))
        jump, prev = max(jump, abs(info["s_m"] - prev)), info["s_m"]
    env.close()
    return {
        "env": env_id, "time_s": round(info["time_s"], 2), "end_reason": info["end_reason"],
        "max_abs_offset_m": round(worst, 3), "max_s_step_m": round(jump, 3),
        "cpu_s": round(time.process_time() - start, 1),
    }  # fmt: skip


def main() -> None:
    warnings.filterwarnings("ignore")
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    ids = sys.argv[2].split(",") if len(sys.argv) > 2 else LANE_ENVS
    for env_id in ids:
        print(json.dumps(run(env_id, duration)), flush=True)


if __name__ == "__main__":
    main()
