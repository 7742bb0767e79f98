"""Gymnasium environments and wrappers that put the SBW vehicle on a road.

Belongs here: the wrapper that embeds the SBW ego vehicle in highway-env
environments, the registered environments (own road, highway-env traffic,
SUMO through libsumo) with friction attached to lanes, their observation and
action spaces, and rendering.  The SBW physics itself lives in
``sbw_eval.stack``; this package only couples it to road and traffic.
"""

from gymnasium.envs.registration import register

register(id="sbw/Road-v0", entry_point="envs.road_env:SbwRoadEnv", max_episode_steps=None)
register(id="sbw/Highway-v0", entry_point="envs.highway:SbwHighwayEnv", max_episode_steps=None)
register(id="sbw/Sumo-v0", entry_point="envs.sumo_env:SbwSumoEnv", max_episode_steps=None)


def __getattr__(name: str) -> object:
    """``envs.SteerByWire``: the highway-env wrapper, imported on first use (highway-env is big)."""
    if name == "SteerByWire":
        from envs.highway import SteerByWire

        return SteerByWire
    raise AttributeError(f"module 'envs' has no attribute {name!r}")


__all__ = ["SteerByWire"]
