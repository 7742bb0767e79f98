"""Drive one episode of an environment with a named driver and summarise it.

Route ends, per environment, when the requested duration outlasts the route:

* ``sbw/Road-v0``: the own road is lengthened, its plan of straights and
  curves repeated end to end (:meth:`envs.road_geometry.RoadSpec.repeated`)
  until it covers the requested time at the set speed plus
  :data:`envs.road_geometry.ROAD_MARGIN_S`: the episode runs the whole ``duration_s``;
* ``sbw/Highway-v0``: highway-env's road is its own (``highway-v0``: one
  straight of 10 km); at its end the episode ends with ``end_reason =
  "route_end"``;
* ``sbw/Sumo-v0``: the SUMO route is the network's (the built-in 3 km route);
  5 m before its end the episode ends with ``"route_end"``.

The result always carries ``requested_duration_s`` beside the simulated
``duration_s`` and the ``end_reason`` (:data:`envs.ego.END_REASONS`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.base import to_action
from drivers.catalogue import lets_go_of_the_wheel, make_driver
from envs.observation import OBS_ANGLE
from sbw_eval.errors import ParameterError
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range

ENV_IDS = ("sbw/Road-v0", "sbw/Highway-v0", "sbw/Sumo-v0")
"""Environments ``drive`` can run."""

DECISION_HZ = 50
"""Driver decisions per second of every env ``drive`` builds."""


def make_env(
    env_id: str,
    surface: str,
    speed_kph: float,
    duration_s: float,
    controller: str | None = None,
    actuator: str | None = None,
) -> Any:
    """One of :data:`ENV_IDS` with a single surface everywhere.

    Parameters
    ----------
    env_id
        Environment id.
    surface
        Surface of the whole road / highway / route.
    speed_kph
        Speed (set speed in traffic) [km/h].
    duration_s
        Time limit [s]; the own road is made long enough for it (module notes).
    controller, actuator
        Feel controller (a built-in or ``package.module:Name``) and hand-wheel
        actuator; ``None`` keeps the env's default.
    """
    surface_mu(surface)
    if env_id == "sbw/Road-v0":
        from envs.road_env import SbwRoadEnv
        from envs.road_geometry import road_for

        road = road_for(surface, speed_kph, duration_s)
        return SbwRoadEnv(
            road=road, speed_kph=speed_kph, duration_s=duration_s, decision_hz=DECISION_HZ,
            controller=controller, actuator=actuator,
        )  # fmt: skip
    if env_id == "sbw/Highway-v0":
        from envs.highway import SbwHighwayEnv

        return SbwHighwayEnv(
            surfaces=(), default_surface=surface, speed_kph=speed_kph, duration_s=duration_s,
            decision_hz=DECISION_HZ, controller=controller, actuator=actuator,
        )  # fmt: skip
    if env_id == "sbw/Sumo-v0":
        from envs.sumo_env import SbwSumoEnv

        return SbwSumoEnv(
            surfaces=surface, speed_kph=speed_kph, duration_s=duration_s, decision_hz=DECISION_HZ,
            controller=controller, actuator=actuator,
        )  # fmt: skip
    raise ParameterError("env", f"must be one of {list(ENV_IDS)}, got {env_id!r}")


def drive(
    env_id: str = "sbw/Road-v0",
    driver: str = "model-based",
    surface: str = "dry",
    speed_kph: float = 80.0,
    duration_s: float = 30.0,
    seed: int = 0,
    controller: str = "proposed",
    actuator: str = "direct",
) -> dict[str, Any]:
    """Drive one episode; returns the ``drive --json`` object.

    Parameters
    ----------
    env_id
        One of :data:`ENV_IDS`.
    driver
        A name of :data:`drivers.catalogue.NAMES` or ``policy:PATH`` (a
        bundle; pickle-bearing paths and ``torch:PATH`` are refused); a
        policy's record (source, normalisation, notes) is returned under
        ``policy``.
    surface
        Surface of the whole road.
    speed_kph
        Speed [km/h].
    duration_s
        Time limit [s].
    seed
        Seed of ``reset`` and of the driver.
    controller
        Feel controller: a built-in name or ``package.module:Name``.
    actuator
        Hand-wheel actuator (:data:`sbw_eval.stack.actuators.ACTUATORS`).
    """
    from sbw_eval.stack.actuators import ACTUATORS
    from sbw_eval.stack.controllers import resolve

    if env_id not in ENV_IDS:
        raise ParameterError("env", f"must be one of {list(ENV_IDS)}, got {env_id!r}")
    surface_mu(surface)
    d = in_range("duration_s", duration_s, 0.1, 3600.0)
    in_range("speed_kph", speed_kph, 10.0, 200.0)
    resolve(controller)  # an unknown controller or plug-in is refused before anything runs
    if actuator not in ACTUATORS:
        raise ParameterError("actuator", f"must be one of {list(ACTUATORS)}, got {actuator!r}")
    agent = make_driver(driver, 1.0 / DECISION_HZ)  # before any simulator starts
    env = make_env(env_id, surface, speed_kph, d, controller, actuator)
    try:
        if lets_go_of_the_wheel(agent):
            env.ego.set_hand_damping(0.0)
        result = _episode(env, env_id, driver, agent, seed)
        record = getattr(agent, "policy_record", None)
        if record is not None:
            result["policy"] = record
        return result
    finally:
        env.close()


def _episode(env: Any, env_id: str, name: str, agent: Any, seed: int) -> dict[str, Any]:
    obs, info = env.reset(seed=seed)
    agent.reset(seed)
    worst = 0.0
    segments: dict[Any, dict[str, Any]] = {}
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
        "driver": name,
        "requested_duration_s": float(env.duration_s),
        "duration_s": float(info["time_s"]),
        "end_reason": str(info["end_reason"]),
        "collided": bool(info.get("collided", False)),
        "left_road": bool(info.get("off_road", False)),
        "diverged": bool(info["diverged"]),
        "max_abs_lateral_offset_m": float(worst),
        "segments": list(segments.values()),
        "final_hand_wheel_angle_deg": float(np.rad2deg(obs[OBS_ANGLE])),
    }
