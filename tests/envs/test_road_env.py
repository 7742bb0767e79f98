import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from drivers.base import to_action
from drivers.preview import PreviewDriver
from envs.observation import N_OBS
from envs.road_env import SbwRoadEnv
from envs.road_geometry import RoadSpec
from sbw_eval.errors import ParameterError
from sbw_eval.stack import kernel as K


def test_gymnasium_env_checker_passes():
    check_env(SbwRoadEnv(render_mode="rgb_array", duration_s=2.0))


def test_registered_id_makes_the_env():
    env = gym.make("envs:sbw/Road-v0")
    obs, info = env.reset(seed=1)
    assert obs.shape == (N_OBS,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert {"mu", "segment_id", "estimated_stiffness_ratio", "gamma", "margin_5_35"} <= set(info)


def run_episode(env, driver, steps):
    obs, info = env.reset(seed=3)
    driver.reset(3)
    hist = []
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        hist.append(obs.copy())
        if term or trunc:
            break
    return np.array(hist), info


def test_same_seed_gives_the_same_trajectory():
    a, _ = run_episode(SbwRoadEnv(), PreviewDriver(), 300)
    b, _ = run_episode(SbwRoadEnv(), PreviewDriver(), 300)
    np.testing.assert_array_equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("surface, speed_kph", [("dry", 80.0), ("wet", 80.0), ("snow", 50.0)])
def test_model_based_driver_keeps_the_lane_for_60_s(surface, speed_kph):
    road = RoadSpec(segments=((1600.0, surface),))
    env = SbwRoadEnv(road=road, speed_kph=speed_kph, duration_s=60.0)
    obs, info = env.reset(seed=0)
    driver = PreviewDriver()
    driver.reset(0)
    worst = 0.0
    for _ in range(3000):
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        worst = max(worst, abs(info["lateral_offset_m"]))
        assert not term
        if trunc:
            break
    assert info["time_s"] == pytest.approx(60.0)
    assert worst < 0.75  # within the lane of 3.5 m with margin


def test_info_reports_the_friction_of_the_segment_under_the_front_axle():
    road = RoadSpec(segments=((100.0, "dry"), (100.0, "wet"), (1400.0, "dry")))
    env = SbwRoadEnv(road=road, speed_kph=72.0)
    obs, info = env.reset(seed=0)
    driver = PreviewDriver()
    seen = {}
    for _ in range(600):
        obs, _, _, _, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        front = info["s_m"] + env.config.vehicle.cg_to_front_m
        if 5.0 < front < 95.0 or 105.0 < front < 195.0 or 205.0 < front < 295.0:
            seen.setdefault(info["segment_id"], set()).add(info["mu"])
    assert seen == {0: {0.85}, 1: {0.5}, 2: {0.85}}


@pytest.mark.parametrize("action", [np.array([np.nan]), np.array([np.inf]), np.zeros(2), "left"])
def test_bad_actions_raise_and_the_env_stays_usable_after_reset(action):
    env = SbwRoadEnv()
    env.reset(seed=0)
    with pytest.raises(ParameterError, match="action"):
        env.step(action)
    env.reset(seed=0)
    obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert np.isfinite(obs).all()


@pytest.mark.parametrize(
    "options, field",
    [
        ({"speed": 50}, "options"),
        ({"speed_kph": -5}, "speed_kph"),
        ({"theta_init_rad": np.nan}, "theta_init_rad"),
    ],
)
def test_bad_reset_options(options, field):
    with pytest.raises(ParameterError, match=field):
        SbwRoadEnv().reset(seed=0, options=options)


def test_step_before_reset_is_an_error():
    with pytest.raises(ParameterError, match="reset"):
        SbwRoadEnv().step(np.zeros(1))


def test_render_gives_an_rgb_image():
    env = SbwRoadEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    img = env.render()
    assert img is not None and img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 5  # not a blank frame


def test_leaving_the_road_terminates():
    env = SbwRoadEnv(speed_kph=80.0)
    env.reset(seed=0)
    for _ in range(2000):
        _, reward, term, trunc, info = env.step(np.array([0.1], dtype=np.float32))
        if term or trunc:
            break
    assert term and info["off_road"] and not info["diverged"] and reward == 0.0


def test_speed_profile_is_followed():
    env = SbwRoadEnv(speed_profile_kph=((0.0, 45.0), (10.0, 49.0)), duration_s=12.0)
    obs, info = env.reset(seed=0)
    assert obs[2] == pytest.approx(45.0 / 3.6, rel=1e-6)
    speeds = {}
    for _ in range(600):
        obs, _, _, trunc, info = env.step(np.zeros(1, dtype=np.float32))
        speeds[round(info["time_s"], 2)] = float(obs[2])
        if trunc:
            break
    assert speeds[5.0] == pytest.approx(47.0 / 3.6, rel=1e-5)
    assert speeds[12.0] == pytest.approx(49.0 / 3.6, rel=1e-5)


@pytest.mark.parametrize(
    "profile, field",
    [
        ((), "speed_profile_kph"),
        (((1.0, 50.0),), "speed_profile_kph"),
        (((0.0, 500.0),), "speed_kph"),
    ],
)
def test_bad_speed_profiles(profile, field):
    with pytest.raises(ParameterError, match=field):
        SbwRoadEnv(speed_profile_kph=profile)


def test_gravel_and_curb_disturb_the_rack():
    road = RoadSpec(segments=((100.0, "dry"), (100.0, "curb"), (100.0, "gravel"), (1300.0, "dry")))
    env = SbwRoadEnv(road=road, speed_kph=72.0)
    obs, info = env.reset(seed=0)
    driver = PreviewDriver()
    dist = {}
    trace = []
    before = int(env.road.segment_at(env.ego.cg_to_front_m))
    for _ in range(900):
        obs, _, term, _, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        assert not term
        after = int(env.road.segment_at(env._s_m + env.ego.cg_to_front_m))
        trace.extend(env.ego.out[:, K.O_RK_DIST])
        if after == before:  # steps that straddle an edge hold samples of both segments
            dist.setdefault(after, []).extend(env.ego.out[:, K.O_RK_DIST])
        before = after
    assert np.all(np.array(dist[0]) == 0.0) and np.all(np.array(dist[3]) == 0.0)
    # one half-sine strike of 40 N·m, 30 ms, where the front axle enters the curb (100 m, 5 s)
    t = np.arange(len(trace)) * 1e-3
    strike = np.nonzero(np.array(trace)[t < 9.0])[0]
    assert strike[-1] - strike[0] + 1 == len(strike) == pytest.approx(30, abs=1)
    assert t[strike[0]] == pytest.approx((100.0 - env.ego.cg_to_front_m) / 20.0, abs=0.03)
    assert max(trace[: strike[-1] + 1]) == pytest.approx(40.0, rel=1e-3)
    gravel = np.array(dist[2])
    assert np.sqrt(np.mean(gravel**2)) == pytest.approx(3.0, rel=0.3)


def test_running_truth_agrees_with_the_offline_windowed_truth():
    from sbw_eval.stack.truth import windowed_stiffness_ratio

    env = SbwRoadEnv(speed_kph=72.0, duration_s=12.0)
    obs, info = env.reset(seed=0)
    driver = PreviewDriver(weave_amplitude_rad=0.3, weave_frequency_hz=0.5)
    driver.reset(0)
    outs, running = [], []
    trunc = False
    while not trunc:
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        assert not term
        outs.append(env.ego.out.copy())
        v = info["true_stiffness_ratio"]
        running.append(np.nan if v is None else v)
    o = np.concatenate(outs)
    offline = windowed_stiffness_ratio(
        np.arange(len(o)) * 1e-3, o[:, K.O_RK_LOAD], o[:, K.O_RK_DYN], o[:, K.O_RK_OMEGA],
        o[:, K.O_KBAR],
    )[env.samples_per_step - 1 :: env.samples_per_step]  # fmt: skip
    running = np.array(running)
    # the running window is a whole number of decisions (3.34 s against 3.333 s offline)
    known = np.isfinite(running) & np.isfinite(offline)
    assert known.sum() > 0.5 * len(running)
    np.testing.assert_allclose(running[known], offline[known], atol=1e-3)


def test_leaving_the_road_says_so():
    env = SbwRoadEnv(speed_kph=80.0)
    env.reset(seed=0)
    info: dict = {}
    for _ in range(2000):
        _, _, term, trunc, info = env.step(np.array([0.1], dtype=np.float32))
        assert (info["end_reason"] is None) == (not (term or trunc))
        if term or trunc:
            break
    assert info["end_reason"] == "left_road"


def test_on_a_test_pad_leaving_the_lane_ends_nothing():
    env = SbwRoadEnv(road=RoadSpec(test_pad=True), speed_kph=80.0, duration_s=6.0)
    env.reset(seed=0)
    left = False
    n = 0
    term = trunc = False
    info: dict = {}
    while not (term or trunc):
        _, _, term, trunc, info = env.step(np.array([0.1], dtype=np.float32))
        left |= info["off_lane"]
        assert not info["off_road"]
        n += 1
    assert left and trunc and not term
    assert info["end_reason"] == "duration" and n == 300


def test_end_of_the_road_is_a_route_end_and_duration_a_duration():
    short = RoadSpec(sections=((60.0, 0.0),), segments=((60.0, "dry"),))
    env = SbwRoadEnv(road=short, speed_kph=72.0, duration_s=30.0)
    env.reset(seed=0)
    trunc = False
    info: dict = {}
    while not trunc:
        _, _, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
        assert not term
    assert info["end_reason"] == "route_end" and info["time_s"] < 4.0
    env = SbwRoadEnv(road=short.repeated(200.0), speed_kph=72.0, duration_s=2.0)
    env.reset(seed=0)
    trunc = False
    while not trunc:
        _, _, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["end_reason"] == "duration" and info["time_s"] == pytest.approx(2.0)


def test_repeated_road_lays_the_plan_end_to_end():
    spec = RoadSpec()
    assert spec.repeated(100.0) is spec
    long = spec.repeated(3.5 * spec.length_m)
    assert long.length_m == pytest.approx(4 * spec.length_m)
    assert long.sections[: len(spec.sections)] == spec.sections
    assert long.segments == spec.segments and long.test_pad == spec.test_pad
    with pytest.raises(ParameterError, match="min_length_m"):
        spec.repeated(-1.0)
    with pytest.raises(ParameterError, match="test_pad"):
        RoadSpec(test_pad=1)  # type: ignore[arg-type]


def test_end_reason_ranks_failures_before_limits():
    from envs.ego import END_REASONS, end_reason

    none = dict(diverged=False, collided=False, left_road=False, route_end=False, time_up=False)
    assert end_reason(**none) is None
    assert end_reason(**{**none, "time_up": True}) == "duration"
    assert end_reason(**{**none, "time_up": True, "route_end": True}) == "route_end"
    assert end_reason(**{**none, "route_end": True, "left_road": True}) == "left_road"
    assert end_reason(**{**none, "left_road": True, "collided": True}) == "collided"
    assert end_reason(**{**none, "collided": True, "diverged": True}) == "diverged"
    assert set(END_REASONS) == {
        "duration",
        "route_end",
        "left_road",
        "collided",
        "diverged",
        "error",
        "timeout",
    }
