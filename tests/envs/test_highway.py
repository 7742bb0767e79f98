import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's ids)
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from drivers.base import to_action
from drivers.preview import PreviewDriver
from envs.highway import FrictionPatch, LaneFriction, SbwHighwayEnv, SbwVehicle, SteerByWire
from envs.observation import OBS_HEADING, OBS_OFFSET
from sbw_eval.errors import ParameterError
from sbw_eval.stack import kernel as K
from sbw_eval.stack.vehicle import S_PSI, S_Y


def drive(env, seconds, seed=0, driver=None, record=None):
    obs, info = env.reset(seed=seed)
    driver = driver or PreviewDriver(decision_dt_s=env.dt_s)
    driver.reset(seed)
    worst = 0.0
    term = trunc = False
    while not (term or trunc) and info["time_s"] < seconds - 1e-9:
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        assert env.observation_space.contains(obs)
        worst = max(worst, abs(info["lateral_offset_m"]))
        if record is not None:
            record.append((obs.copy(), dict(info)))
    return info, worst, term, trunc


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["highway-v0", "merge-v0", "roundabout-v0", "racetrack-v0"])
def test_wrapper_replaces_the_ego_and_drives_on_each_highway_env(env_id):
    env = SteerByWire(gym.make(env_id), duration_s=30.0)
    record: list = []
    info, _, term, _ = drive(env, 4.0, seed=1, record=record)
    inner = env.unwrapped
    car = inner.controlled_vehicles[0]
    assert isinstance(car, SbwVehicle) and car is inner.vehicle and car is env.car
    assert sum(v is car for v in inner.road.vehicles) == 1
    assert hasattr(car, "target_speed") and hasattr(car, "speed_index")
    # the wrapped scene sees the SBW pose: ISO (x, y, ψ) mirrored into highway-env's frame
    x, y, psi = env.ego.pose
    np.testing.assert_allclose(car.position, [x, -y])
    assert car.heading == pytest.approx(-psi)
    assert info["s_m"] - record[0][1]["s_m"] > 5.0  # it moved by our dynamics
    assert info["crashed"] == bool(car.crashed)
    for _, i in record:
        assert {"mu", "segment_id", "estimated_stiffness_ratio", "gamma", "traffic_reward"} <= set(
            i
        )
        assert np.isfinite(i["traffic_reward"])
    if env_id == "roundabout-v0":
        # the entry has no yielding cruise: an episode may end in highway-env's own
        # collision; either way it ends cleanly, on the planned roads of the ring
        assert term or info["time_s"] == pytest.approx(4.0)
        assert env.plan.lanes[1][:2] == ("ses", "se")
    else:
        assert not term


@pytest.mark.slow
def test_racetrack_is_followed_for_20_s_on_snow():
    # 20 km/h: the tightest arcs (15 m) then need 2 m/s², inside snow's 0.3 g
    env = SteerByWire(
        gym.make("racetrack-v0"), default_surface="snow", speed_kph=20.0, duration_s=20.0
    )
    info, worst, term, trunc = drive(env, 20.0, seed=1)
    assert not term and trunc
    assert info["mu"] == pytest.approx(0.3) and info["surface"] == "snow"
    assert worst < 1.6  # racetrack lanes are 5 m wide; curves of 15–25 m radius
    assert env._plan_k >= 4  # through several arcs of the track


# highway-v0 is straight: the curve on snow is the racetrack test above
@pytest.mark.slow
@pytest.mark.parametrize("surface, speed_kph", [("dry", 80.0), ("wet", 80.0), ("snow", 50.0)])
def test_model_based_driver_keeps_the_lane_for_60_s_in_traffic(surface, speed_kph):
    env = SbwHighwayEnv(
        vehicles=20, surfaces=(), default_surface=surface, speed_kph=speed_kph, duration_s=60.0
    )
    info, worst, term, trunc = drive(env, 60.0, seed=0)
    assert not term and trunc
    assert info["time_s"] == pytest.approx(60.0)
    assert info["traffic_vehicles"] >= 20
    assert not info["crashed"]
    assert worst < 0.75  # 4 m lanes


@pytest.mark.slow
def test_friction_patches_reach_info_and_the_estimator_follows_them():
    env = SbwHighwayEnv(vehicles=20, duration_s=60.0)  # wet from 600 m to 1200 m
    driver = PreviewDriver(decision_dt_s=env.dt_s, weave_amplitude_rad=0.25, weave_frequency_hz=0.5)
    record: list = []
    _, _, term, _ = drive(env, 60.0, seed=0, driver=driver, record=record)
    assert not term
    a = env.ego.cg_to_front_m
    est = {}
    for _, i in record:
        front = i["s_m"] + a
        if not (595.0 < front < 605.0 or 1195.0 < front < 1205.0):
            assert i["mu"] == (0.5 if 600.0 <= front < 1200.0 else 0.85)
        est[round(i["time_s"], 2)] = i["estimated_stiffness_ratio"]
    truth = {round(i["time_s"], 2): i["true_stiffness_ratio"] for _, i in record}
    dry_before, wet, dry_after = est[18.0], est[45.0], est[60.0]
    assert wet < dry_before - 0.05 and wet < dry_after - 0.05
    for t in (18.0, 45.0, 60.0):
        assert truth[t] is not None and abs(est[t] - truth[t]) < 0.1


@pytest.mark.slow
def test_same_seed_gives_the_same_trajectory():
    runs = []
    for _ in range(2):
        rec: list = []
        drive(SbwHighwayEnv(vehicles=10, duration_s=5.0), 5.0, seed=4, record=rec)
        runs.append(np.array([o for o, _ in rec]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_gymnasium_env_checker_passes():
    env = gym.make("envs:sbw/Highway-v0", vehicles=5, duration_s=2.0, render_mode="rgb_array")
    check_env(env.unwrapped)


def test_sb3_env_checker_passes():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3_checker.check_env(SbwHighwayEnv(vehicles=5, duration_s=2.0), warn=True)


def test_render_gives_an_rgb_image():
    env = SbwHighwayEnv(vehicles=5, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.std() > 0


@pytest.mark.parametrize("action", [np.array([np.nan]), np.array([np.inf]), np.zeros(2), "left"])
def test_bad_actions_raise_and_the_env_stays_usable_after_reset(action):
    env = SbwHighwayEnv(vehicles=5)
    env.reset(seed=0)
    with pytest.raises(ParameterError, match="action"):
        env.step(action)
    env.reset(seed=0)
    obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert np.isfinite(obs).all()


@pytest.mark.parametrize(
    "options, field",
    [
        ({"speed_kph": 500.0}, "speed_kph"),
        ({"speed_kph": np.nan}, "speed_kph"),
        ({"x": 1}, "options"),
    ],
)
def test_bad_reset_options(options, field):
    with pytest.raises(ParameterError, match=field):
        SbwHighwayEnv(vehicles=5).reset(seed=0, options=options)


def test_step_before_reset_is_an_error():
    with pytest.raises(ParameterError, match="reset"):
        SbwHighwayEnv(vehicles=5).step(np.zeros(1, dtype=np.float32))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"road": ("0", "1"), "surface": "lava"}, "surface"),
        ({"road": ("0", "1"), "surface": "wet", "start_m": 10.0, "end_m": 5.0}, "end_m"),
        ({"road": ("0",), "surface": "wet"}, "road"),
        ({"road": ("0", "1"), "surface": "wet", "lane": -1}, "lane"),
    ],
)
def test_bad_friction_patches(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        FrictionPatch(**kwargs)


def test_lane_friction_lookup_by_road_lane_and_range():
    table = LaneFriction(
        [
            FrictionPatch(road=("a", "b"), surface="wet", start_m=10.0, end_m=20.0),
            FrictionPatch(road=("a", "b"), surface="ice", start_m=15.0, end_m=20.0, lane=1),
        ]
    )
    assert table.lookup(("a", "b", 0), 5.0) == (0.85, "dry", 0)
    assert table.lookup(("a", "b", 0), 12.0) == (0.5, "wet", 1)
    assert table.lookup(("a", "b", 0), 17.0) == (0.5, "wet", 1)
    assert table.lookup(("a", "b", 1), 17.0) == (0.1, "ice", 2)
    assert table.lookup(("b", "c", 1), 17.0)[0] == 0.85


def test_not_a_highway_env_is_refused():
    with pytest.raises(ParameterError, match="env"):
        SteerByWire(gym.make("CartPole-v1"))


def test_observation_is_left_positive():
    env = SbwHighwayEnv(vehicles=0, surfaces=())
    obs, _ = env.reset(seed=0)
    assert obs[OBS_OFFSET] == pytest.approx(0.0, abs=1e-6)  # starts on the lane centre
    # move the car 0.5 m to the left (ISO y; highway-env's y points right) and turn it left
    env.ego._arrays.state[0, K.K_VEH + S_Y] += 0.5
    env.ego._arrays.state[0, K.K_VEH + S_PSI] += 0.05
    env._sync_car()
    env.ref.track(env.car.position, env._speed_mps)
    obs = env._observation()
    assert obs[OBS_OFFSET] == pytest.approx(0.5, abs=1e-6)
    assert obs[OBS_HEADING] == pytest.approx(0.05, abs=1e-6)


def test_a_lane_patch_is_felt_in_that_lane_only():
    env = SbwHighwayEnv(vehicles=0, surfaces=(), duration_s=5.0)
    env.reset(seed=0)
    start_lane = env.car.lane_index[2]
    other = 0 if start_lane != 0 else 1
    patch = FrictionPatch(road=("0", "1"), surface="ice", lane=other)
    env = SbwHighwayEnv(vehicles=0, surfaces=(patch,), duration_s=5.0)
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["mu"] == pytest.approx(0.85)  # the start lane is dry
    lane = env.unwrapped.road.network.get_lane(("0", "1", other))
    x, _, _ = env.ego.pose
    state = env.ego._arrays.state[0]
    state[K.K_VEH + S_Y] = -lane.position(x, 0.0)[1]  # ISO y of that lane's centre
    env._sync_car()
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["mu"] == pytest.approx(0.1) and info["surface"] == "ice"


def test_a_patch_shorter_than_one_decision_is_still_felt():
    env = SbwHighwayEnv(vehicles=0, surfaces=(), duration_s=5.0)
    env.reset(seed=0)
    x0 = env.car.position[0]
    hits = []
    for start in (x0 + 40.0, x0 + 40.13, x0 + 40.27):
        patch = FrictionPatch(road=("0", "1"), surface="curb", start_m=start, end_m=start + 0.3)
        env = SbwHighwayEnv(vehicles=0, surfaces=(patch,), duration_s=5.0)
        env.reset(seed=0)
        peak = 0.0
        for _ in range(150):
            env.step(np.zeros(1, dtype=np.float32))
            peak = max(peak, float(np.abs(env.ego.out[:, K.O_RK_DIST]).max()))
        hits.append(peak)
    assert all(h == pytest.approx(40.0, rel=0.01) for h in hits)


@pytest.mark.parametrize(
    "patch, field",
    [
        (FrictionPatch(road=("1", "2"), surface="wet"), "road"),
        (FrictionPatch(road=("0", "1"), surface="wet", lane=9), "lane"),
    ],
)
def test_patches_the_env_does_not_have_are_refused(patch, field):
    with pytest.raises(ParameterError, match=field):
        SbwHighwayEnv(vehicles=0, surfaces=(patch,)).reset(seed=0)
