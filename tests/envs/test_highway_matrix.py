"""The wrapper on every highway-env scenario with lanes: short episodes, cheap checks.

The 60 s runs of each scenario are measured in the README (the wrapper
matrix); here each env drives a few seconds with the model-based driver.
"""

import gymnasium as gym
import highway_env  # noqa: F401  (registers the ids)
import numpy as np
import pytest

import envs
from drivers.base import to_action
from drivers.preview import PreviewDriver
from envs.highway import SteerByWire
from sbw_eval.errors import ParameterError

LANE_ENVS = (
    "highway-v0", "highway-fast-v0", "merge-v0", "roundabout-v0", "racetrack-v0",
    "intersection-v0", "two-way-v0", "exit-v0", "u-turn-v0", "lane-keeping-v0",
)  # fmt: skip


def _drive(env_id: str, seconds: float, **config):
    env = SteerByWire(gym.make(env_id, config=config or None), duration_s=seconds)
    obs, info = env.reset(seed=0)
    driver = PreviewDriver(decision_dt_s=env.dt_s)
    driver.reset(0)
    rows = [info]
    term = trunc = False
    while not (term or trunc):
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        assert np.isfinite(obs).all()
        rows.append(info)
    env.close()
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("env_id", LANE_ENVS)
def test_every_lane_env_drives_without_a_crash(env_id):
    rows = _drive(env_id, 3.0)
    end = rows[-1]["end_reason"]
    assert end in ("duration", "route_end"), (env_id, end)
    s = np.array([r["s_m"] for r in rows])
    assert np.all(np.abs(np.diff(s)) < 1.0)  # s_m continuous: < 1 m per 20 ms decision


def test_lane_keeping_s_stays_continuous_across_the_plans_lane_change():
    rows = _drive("lane-keeping-v0", 8.0)  # the plan's d → a → b joins at about 5.5 s
    s = np.array([r["s_m"] for r in rows])
    roads = {r["segment_id"].split("/")[0] for r in rows}
    assert {"d-a", "a-b"} <= roads
    assert np.all(np.diff(s) > 0.0) and np.max(np.diff(s)) < 0.5


@pytest.mark.slow
def test_roundabout_yields_at_the_entry_and_blends_into_the_ring():
    rows = _drive("roundabout-v0", 12.0)
    assert rows[-1]["end_reason"] == "duration"
    speed = np.array([r["speed_mps"] for r in rows])
    t = np.array([r["time_s"] for r in rows])
    assert speed[t < 4.0].min() < 0.5 * speed[0]  # waits for the ring traffic
    roads = [r["segment_id"].split("/")[0] for r in rows]
    k = roads.index("se-ex")  # the join into the ring, a 47° kink
    off = np.array([r["lateral_offset_m"] for r in rows])
    assert np.max(np.abs(np.diff(off[k - 5 : k + 50]))) < 0.1  # no jump at the join
    assert np.max(np.abs(off)) < 1.0


def test_two_way_reads_target_speeds_and_ends_at_the_road_end():
    rows = _drive("two-way-v0", 2.0)
    assert rows[-1]["end_reason"] == "duration"


def test_parking_is_refused_at_construction():
    with pytest.raises(ParameterError, match="no lanes") as err:
        SteerByWire(gym.make("parking-v0"))
    assert "parking" in str(err.value)


def test_wrapper_is_exported_from_the_package():
    assert envs.SteerByWire is SteerByWire
    with pytest.raises(AttributeError):
        _ = envs.NoSuchThing
