"""``gym.make(..., controller=..., actuator=...)`` on the three registered envs."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the envs)
from sbw_eval.errors import SbwError

EXAMPLE = "examples.custom_controller.spring_damper:SPRING_DAMPER"


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["sbw/Road-v0", "sbw/Highway-v0", "sbw/Sumo-v0"])
def test_controller_and_actuator_keywords_reach_the_ego(env_id: str) -> None:
    env = gym.make(env_id, controller="admittance", actuator="geared", duration_s=1.0)
    try:
        cfg = env.get_wrapper_attr("ego").config  # the highway env is a wrapper
        assert cfg.controller == "admittance" and cfg.actuator == "geared"
        env.reset(seed=0)
        _, _, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
        assert not (term or trunc) and np.isfinite(info["hand_wheel_angle_rad"])
    finally:
        env.close()


@pytest.mark.slow
def test_a_plug_in_controller_by_import_path() -> None:
    env = gym.make("sbw/Road-v0", controller=EXAMPLE, duration_s=1.0)
    try:
        assert env.unwrapped.ego.config.controller == EXAMPLE
        env.reset(seed=0)
        env.step(np.zeros(1, dtype=np.float32))
    finally:
        env.close()


@pytest.mark.parametrize(("kw", "value"), [("controller", "no-such"), ("actuator", "hydraulic")])
def test_unknown_names_are_refused(kw: str, value: str) -> None:
    with pytest.raises(SbwError, match=kw):
        gym.make("sbw/Road-v0", **{kw: value})
