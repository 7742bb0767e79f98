"""Drive one episode of an environment with a named driver and summarise it."""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.base import to_action
from drivers.catalogue import make_driver
from envs.observation import OBS_ANGLE
from envs.road_env import SbwRoadEnv
from envs.road_geometry import RoadSpec
from sbw_eval.errors import ParameterError
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range

ENV_IDS = ("sbw/Road-v0",)
"""Environments ``drive`` can run."""


def drive(
    env_id: str = "sbw/Road-v0",
    driver: str = "model-based",
    surface: str = "dry",
    speed_kph: float = 80.0,
    duration_s: float = 30.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Drive one episode; returns the ``drive --json`` object.

    Parameters
    ----------
    env_id
        One of :data:`ENV_IDS`.
    driver
        A name of :data:`drivers.catalogue.DRIVERS`.
    surface
        Surface of the whole road.
    speed_kph
        Constant speed [km/h].
    duration_s
        Time limit [s].
    seed
        Seed of ``reset`` and of the driver.
    """
    if env_id not in ENV_IDS:
        raise ParameterError("env", f"must be one of {list(ENV_IDS)}, got {env_id!r}")
    surface_mu(surface)
    d = in_range("duration_s", duration_s, 0.1, 3600.0)
    road = RoadSpec(segments=((RoadSpec().length_m, surface),))
    env = SbwRoadEnv(road=road, speed_kph=speed_kph, duration_s=d)
    agent = make_driver(driver, env.dt_s)
    obs, info = env.reset(seed=seed)
    agent.reset(seed)
    worst = 0.0
    segments: dict[int, dict[str, Any]] = {}
    term = trunc = False
    while not (term or trunc):
        obs, _, term, trunc, info = env.step(to_action(agent.act(obs, info), env.max_torque_nm))
        worst = max(worst, abs(info["lateral_offset_m"]))
        seg = segments.setdefault(
            info["segment_id"], {"segment_id": info["segment_id"], "surface": info["surface"]}
        )
        seg["mu"] = info["mu"]
        seg["true_stiffness_ratio"] = info["true_stiffness_ratio"]
        seg["estimated_stiffness_ratio"] = info["estimated_stiffness_ratio"]
    return {
        "env": env_id,
        "driver": driver,
        "duration_s": float(info["time_s"]),
        "collided": False,  # no traffic on this road
        "left_road": bool(info.get("off_road", False)),
        "diverged": bool(info["diverged"]),
        "max_abs_lateral_offset_m": float(worst),
        "segments": [segments[k] for k in sorted(segments)],
        "final_hand_wheel_angle_deg": float(np.rad2deg(obs[OBS_ANGLE])),
    }
