"""The SBW wrapper keeps the contracts of Gymnasium and highway-env, env by env.

For every env highway-env registers, the wrapper either serves it or refuses
it at construction with one line naming why.  Served envs pass Gymnasium's
and Stable-Baselines3's checkers (directly and re-created through
``env.spec``), seed and reset like the stock env, keep the wrapped env's
configuration and ``info`` keys, render to ``rgb_array``, are re-created by
vector envs, and drive 200 decisions with a zero action and with the
model-based driver.  Written from the contract (``gymnasium.utils.env_checker``,
``highway_env.envs.common.abstract.AbstractEnv``).  A fast subset runs by
default; the whole matrix is marked slow.
"""

import functools
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's ids)
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common import env_checker as sb3_checker
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import envs  # noqa: F401  (registers the ids)
from drivers.base import to_action
from drivers.preview import PreviewDriver
from envs.highway import SbwHighwayEnv, SteerByWire, refusal_reason
from sbw_eval.errors import ParameterError

REGISTERED = tuple(
    sorted(k for k, s in gym.registry.items() if str(s.entry_point).startswith("highway_env"))
)

REFUSED = {
    "parking-v0": "goal-conditioned",
    "parking-ActionRepeat-v0": "goal-conditioned",
    "parking-parked-v0": "goal-conditioned",
    "intersection-multi-agent-v0": "multi-agent",
    "intersection-multi-agent-v1": "multi-agent",
    "intersection-multi-agent-v2": "multi-agent",
    "random-road-v0": "parking task",
}
"""Envs the wrapper refuses, and the word its one-line reason names."""

ACCEPTED = tuple(k for k in REGISTERED if k not in REFUSED)

NO_RENDER_MODE = {"lane-keeping-v0": "LaneKeepingEnv.__init__ takes no render_mode argument"}
"""Stock envs that cannot be made with a render mode (a highway-env 1.12 limitation)."""

FAST = ("highway-v0", "roundabout-v0", "racetrack-v0", "lane-keeping-v0")
"""One env per kind of action and road (discrete, routed ring, continuous, no time limit)."""


def _matrix(ids):
    return [i if i in FAST else pytest.param(i, marks=pytest.mark.slow) for i in ids]


def _make(env_id: str, **kwargs):
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.DependencyNotInstalled as err:  # random-road-v0 needs `noise`
        pytest.skip(f"{env_id}: {err}")


def _wrapped(env_id: str, render_mode: str | None = None, **kwargs) -> SteerByWire:
    made = _make(env_id) if render_mode is None else _make(env_id, render_mode=render_mode)
    return SteerByWire(made, **kwargs)


def _quiet_check(env, env_id: str) -> None:
    """Gymnasium's checker; its one warning about a wrapper being checked is expected."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        check_env(env, skip_render_check=env_id in NO_RENDER_MODE)


def test_every_registered_env_is_either_accepted_or_refused():
    assert set(REGISTERED) == set(ACCEPTED) | set(REFUSED), "a highway-env id is in neither list"
    assert len(ACCEPTED) == 25


@pytest.mark.parametrize("env_id", sorted(REFUSED))
def test_refused_envs_are_refused_at_construction_with_one_line(env_id):
    inner = _make(env_id)
    with pytest.raises(ParameterError) as err:
        SteerByWire(inner)
    text = str(err.value)
    assert "\n" not in text and REFUSED[env_id] in text and env_id in text
    assert refusal_reason(inner) is not None


def test_random_road_is_refused_even_where_its_optional_dependency_is_missing():
    from highway_env.envs.random_road_env import RandomRoadEnv

    env = RandomRoadEnv.__new__(RandomRoadEnv)  # not reset: making it needs `noise`
    env.config, env.road = RandomRoadEnv.default_config(), None
    with pytest.raises(ParameterError, match="parking task") as err:
        SteerByWire(env)
    assert "\n" not in str(err.value)


def test_a_config_that_makes_the_env_multi_agent_is_refused_at_reset():
    env = _wrapped("intersection-v0")
    multi = {"controlled_vehicles": 2, "action": {"type": "MultiAgentAction",
             "action_config": {"type": "DiscreteMetaAction"}}}  # fmt: skip
    with pytest.raises(ParameterError, match="multi-agent"):
        env.reset(seed=0, options={"config": multi})


@pytest.mark.slow
@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_gymnasium_checker_passes_directly_and_through_the_spec(env_id):
    env = _wrapped(env_id, duration_s=5.0)
    _quiet_check(env, env_id)
    spec = env.spec
    assert spec is not None and spec.additional_wrappers[-1].name == "SteerByWire"
    again = gym.make(spec)  # re-created from the recorded constructor arguments
    assert isinstance(again, SteerByWire) and again.duration_s == 5.0
    _quiet_check(again, env_id)


@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_sb3_checker_passes(env_id):
    sb3_checker.check_env(_wrapped(env_id, duration_s=5.0), warn=True)


def test_the_registered_sbw_highway_env_passes_both_checkers_and_recreates_itself():
    env = gym.make("envs:sbw/Highway-v0", vehicles=3, duration_s=2.0)
    _quiet_check(env, "sbw/Highway-v0")
    assert env.spec.id == "sbw/Highway-v0" and env.spec.kwargs["vehicles"] == 3
    assert type(env.unwrapped).__name__ == "HighwayEnv"  # .unwrapped is the stock env
    sb3_checker.check_env(SbwHighwayEnv(vehicles=3, duration_s=2.0), warn=True)
    direct = SbwHighwayEnv(vehicles=4, lanes=2, duration_s=3.0)
    again = direct.spec.make()
    assert again.unwrapped.config["lanes_count"] == 2
    assert again.get_wrapper_attr("duration_s") == 3.0


@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_same_seed_same_episode_start_and_reset_options_reach_the_wrapped_env(env_id):
    env = _wrapped(env_id)
    obs_a, _ = env.reset(seed=7)
    pos_a = np.array(env.car.position)
    obs_b, _ = env.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(pos_a, env.car.position)
    env.reset(seed=7, options={"config": {"duration": 0.5}, "speed_kph": 30.0})
    assert env.unwrapped.config["duration"] == 0.5 and env.duration_s == 0.5
    assert env.car.speed == pytest.approx(30.0 / 3.6)
    trunc = term = False
    steps = 0
    while not (trunc or term):
        _, _, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
        steps += 1
    assert info["end_reason"] in ("duration", "collided")
    assert steps <= round(0.5 / env.dt_s)


@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_the_wrapper_changes_no_key_of_the_wrapped_config(env_id):
    stock = _make(env_id).unwrapped
    stock.reset(seed=1)
    env = _wrapped(env_id)
    env.reset(seed=1)
    assert set(env.unwrapped.config) == set(stock.config)
    for key, value in stock.config.items():
        assert str(env.unwrapped.config[key]) == str(value), key
    limit = stock.config.get("duration")
    assert env.duration_s == (60.0 if limit is None else float(limit))
    assert env.traffic_hz == stock.config["simulation_frequency"]


def test_a_config_duration_is_honoured_and_a_contradicting_rate_is_refused():
    env = SteerByWire(gym.make("highway-v0", config={"duration": 1}))
    env.reset(seed=0)
    assert env.unwrapped.config["duration"] == 1 and env.duration_s == 1.0
    with pytest.raises(ParameterError, match="simulation_frequency=15"):
        SteerByWire(gym.make("highway-v0"), traffic_hz=20)
    fast = SteerByWire(gym.make("highway-v0", config={"simulation_frequency": 20}))
    assert fast.traffic_hz == 20 and fast.unwrapped.config["policy_frequency"] == 1


@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_info_keeps_the_wrapped_envs_keys_and_adds_the_sbw_ones(env_id):
    env = _wrapped(env_id)
    _, info = env.reset(seed=2)
    for _ in range(10):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    inner = env.unwrapped
    stock_keys = set(inner._info(None, env._neutral_action()))
    assert {"speed", "crashed", "action"} <= stock_keys <= set(info)
    assert {"mu", "surface", "s_m", "lateral_offset_m", "gamma", "end_reason"} <= set(info)
    assert info["speed"] == pytest.approx(env.car.speed, abs=1.0)  # at the last traffic tick
    assert set(env.passed_through_info_keys) == stock_keys - {"crashed"}


def test_highway_rewards_and_the_finite_mdp_read_the_sbw_car():
    pytest.importorskip("finite_mdp")
    env = _wrapped("highway-v0")
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    mdp = env.unwrapped.to_finite_mdp()
    assert mdp.transition.shape[0] > 0


def test_the_car_answers_highway_envs_speed_index_queries():
    env = _wrapped("highway-v0")
    env.reset(seed=0)
    car = env.car
    assert car.index_to_speed(car.speed_to_index(car.target_speeds[-1])) == car.target_speeds[-1]


@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_render_gives_an_rgb_array_with_the_sbw_car(env_id):
    if env_id in NO_RENDER_MODE:
        pytest.skip(NO_RENDER_MODE[env_id])
    env = _wrapped(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def _from_spec(spec):
    return gym.make(spec)


@pytest.mark.slow
def test_vector_envs_recreate_the_wrapper():
    spec = _wrapped("highway-v0", duration_s=2.0, speed_kph=70.0).spec
    make = functools.partial(_from_spec, spec)
    action = np.zeros((2, 1), dtype=np.float32)
    for vec in (
        gym.vector.SyncVectorEnv([make, make]),
        gym.vector.AsyncVectorEnv([make, make]),
    ):
        obs, infos = vec.reset(seed=3)
        assert obs.shape == (2, 11) and "mu" in infos
        obs, *_ = vec.step(action)
        assert np.isfinite(obs).all()
        vec.close()
    for sb3 in (DummyVecEnv([make, make]), SubprocVecEnv([make, make])):
        sb3.seed(3)
        obs = sb3.reset()
        assert obs.shape == (2, 11)
        obs, _, _, infos = sb3.step(action)
        assert np.isfinite(obs).all() and "speed" in infos[0]
        sb3.close()


def _run(env_id: str, driver: bool, steps: int = 200):
    env = _wrapped(env_id)
    obs, info = env.reset(seed=0)
    pilot = PreviewDriver(decision_dt_s=env.dt_s)
    pilot.reset(0)
    for _ in range(steps):
        torque = pilot.act(obs, info) if driver else 0.0
        obs, reward, term, trunc, info = env.step(to_action(torque, env.max_torque_nm))
        assert np.isfinite(obs).all() and np.isfinite(reward)
        if term or trunc:
            obs, info = env.reset()
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("driver", [False, True], ids=["zero-action", "model-based"])
@pytest.mark.parametrize("env_id", _matrix(ACCEPTED))
def test_every_accepted_env_runs_200_decisions(env_id, driver):
    _run(env_id, driver)
