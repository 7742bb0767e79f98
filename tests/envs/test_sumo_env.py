"""``sbw/Sumo-v0``: the SBW ego in SUMO traffic through libsumo.

libsumo runs one simulation per process, so every env made here is closed
by the ``make_env`` fixture, and the environment checkers (whose render
check would build a second instance) run in subprocesses.
"""

import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import libsumo
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from drivers.base import to_action
from drivers.catalogue import make_driver
from drivers.preview import PreviewDriver
from envs.longitudinal import CruiseParams
from envs.observation import N_OBS
from envs.sumo_env import EGO_ID, SbwSumoEnv
from envs.sumo_net import (
    DEFAULT_NET_FILE,
    DEFAULT_ROUTE_FILE,
    NETWORK_DIR,
    LaneApi,
    LanePath,
    NetworkSpec,
    build_network,
    write_plain_files,
)
from sbw_eval.errors import ConfigFileError, ParameterError, SimulationError
from sbw_eval.stack import kernel as K
from sbw_eval.studies.env_bench import sumo_env_rtf
from sbw_eval.surfaces import SURFACE_MU

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def make_env():
    """Build envs that are closed after the test, whatever happens."""
    made = []

    def factory(**kwargs):
        env = SbwSumoEnv(**kwargs)
        made.append(env)
        return env

    try:
        yield factory
    finally:
        for env in made:
            env.close()


def run_python(code, timeout_s=300):
    """Run ``code`` in a fresh interpreter (its own libsumo); returns stdout."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True,
        text=True, timeout=timeout_s, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


def drive(env, driver, seed=0, steps=None):
    """One episode; returns the infos of every step and whether it terminated."""
    obs, info = env.reset(seed=seed)
    driver.reset(seed)
    infos = []
    term = trunc = False
    while not (term or trunc) and (steps is None or len(infos) < steps):
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        infos.append(info)
    return infos, term


class WeavingPreviewDriver(PreviewDriver):
    """The preview driver with a 0.3 Hz weave added to its target: lateral excitation."""

    def __init__(self, amplitude_rad=0.12, frequency_hz=0.3, decision_dt_s=0.02):
        super().__init__(decision_dt_s=decision_dt_s)
        self.amplitude_rad, self.frequency_hz, self.dt_s = (
            amplitude_rad,
            frequency_hz,
            decision_dt_s,
        )
        self.t_s = 0.0

    def reset(self, seed=None):
        super().reset(seed)
        self.t_s = 0.0

    def desired_angle_rad(self, obs):
        weave = self.amplitude_rad * np.sin(2 * np.pi * self.frequency_hz * self.t_s)
        return super().desired_angle_rad(obs) + weave

    def act(self, obs, info):
        torque = super().act(obs, info)
        self.t_s += self.dt_s
        return torque


# --------------------------------------------------------------------------- checkers
@pytest.mark.slow
def test_gymnasium_env_checker_passes():
    out = run_python(
        """
        import warnings
        import gymnasium as gym
        from gymnasium.utils.env_checker import check_env
        import envs
        from envs.sumo_env import SbwSumoEnv

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env = SbwSumoEnv(render_mode="rgb_array", duration_s=2.0, vehicles=20)
            check_env(env)  # no spec: the render check renders this env, builds no second
            env.close()
            env = gym.make("sbw/Sumo-v0", duration_s=2.0, vehicles=20)
            # with a spec, the render and close checks would make a second env while this
            # one runs, which the one-per-process guard refuses
            check_env(env.unwrapped, skip_render_check=True, skip_close_check=True)
            env.close()
            env.close()  # closing twice is allowed
        found = [str(w.message) for w in caught if "not having a spec" not in str(w.message)]
        print("WARNINGS", found)
        """
    )
    assert "WARNINGS []" in out


@pytest.mark.slow
def test_sb3_env_checker_passes():
    pytest.importorskip("stable_baselines3")
    run_python(
        """
        import warnings
        from stable_baselines3.common.env_checker import check_env
        from envs.sumo_env import SbwSumoEnv

        for mode in (None, "rgb_array"):
            env = SbwSumoEnv(duration_s=2.0, vehicles=20, render_mode=mode)
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # every checker warning is a finding
                check_env(env, warn=True)
            env.close()
        """
    )


def test_registered_id_makes_the_env():
    env = gym.make("sbw/Sumo-v0", vehicles=5, duration_s=1.0)
    try:
        obs, info = env.reset(seed=1)
        assert obs.shape == (N_OBS,) and obs.dtype == np.float32
        assert env.observation_space.contains(obs)
        assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        keys = {"mu", "segment_id", "surface", "s_m", "lateral_offset_m", "lane_id", "collided"}
        assert keys | {"estimated_stiffness_ratio", "gamma", "margin_5_35"} <= set(info)
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        assert "off_road" in info
    finally:
        env.close()


# --------------------------------------------------------------------------- behaviour
def test_same_seed_gives_the_same_trajectory(make_env):
    env = make_env(vehicles=25)

    def run(seed):
        infos, _ = drive(env, make_driver("model-based", env.dt_s), seed=seed, steps=250)
        traffic = sorted(
            (v, libsumo.vehicle.getPosition(v)) for v in libsumo.vehicle.getIDList() if v != EGO_ID
        )
        return [
            (i["lateral_offset_m"], i["speed_mps"], i["hand_wheel_angle_rad"]) for i in infos
        ], traffic

    a, traffic_a = run(3)
    b, traffic_b = run(3)
    _, traffic_c = run(4)
    assert a == b and traffic_a == traffic_b
    assert traffic_a != traffic_c  # SUMO's seed comes from the reset seed


@pytest.mark.slow
@pytest.mark.parametrize("surface, speed_kph", [("dry", 80.0), ("wet", 80.0), ("snow", 50.0)])
def test_model_based_driver_keeps_the_lane_for_60_s_in_traffic(make_env, surface, speed_kph):
    env = make_env(surfaces=surface, speed_kph=speed_kph, vehicles=25, duration_s=60.0)
    infos, term = drive(env, make_driver("model-based", env.dt_s))
    last = infos[-1]
    assert not term and not last["collided"]
    assert last["time_s"] == pytest.approx(60.0)
    assert min(i["traffic_vehicles"] for i in infos) >= 20
    assert {i["mu"] for i in infos} == {SURFACE_MU[surface]}
    assert max(abs(i["lateral_offset_m"]) for i in infos) < 0.75  # lane of 3.5 m, with margin
    assert {i["lane_index"] for i in infos} == {1}
    curved = [i for i in infos if i["edge_id"] == "e1"]  # the 400 m left curve
    assert len(curved) > 500
    assert min(i["speed_mps"] for i in infos) > 0.75 * speed_kph / 3.6  # slowed by leaders at most


@pytest.mark.slow
def test_info_reports_the_friction_of_the_lane_under_the_front_axle(make_env):
    # 600 m dry, 800 m wet, dry: the 400 m right curve e3, then the 400 m straight e4, where
    # the run ends (90 s at 80 km/h: 15 s into e4)
    surfaces = ["dry", "wet", "wet", "dry", "dry", "dry", "dry"]
    env = make_env(surfaces=surfaces, vehicles=20, duration_s=90.0)
    obs, info = env.reset(seed=1)
    driver = WeavingPreviewDriver(decision_dt_s=env.dt_s)
    driver.reset(1)
    lengths = {e: libsumo.lane.getLength(f"{e}_1") for e in env.route_edges}
    rows = []
    term = trunc = False
    while not (term or trunc):
        obs, _, term, trunc, info = env.step(to_action(driver.act(obs, info), env.max_torque_nm))
        # where SUMO itself has the ego's front bumper (0.9 m ahead of the axle)
        road, pos = libsumo.vehicle.getRoadID(EGO_ID), libsumo.vehicle.getLanePosition(EGO_ID)
        rows.append((info, road, pos))
    assert not term
    checked = {}
    for info, road, pos in rows:
        if road in lengths and 5.0 < pos < lengths[road] - 5.0:
            assert info["edge_id"] == road
            assert info["mu"] == SURFACE_MU[surfaces[env.route_edges.index(road)]]
            assert info["surface"] == surfaces[env.route_edges.index(road)]
            checked.setdefault(road, set()).add(info["mu"])
    assert checked["e0"] == {0.85} and checked["e1"] == checked["e2"] == {0.5}
    assert checked["e3"] == checked["e4"] == {0.85}

    def mean_estimate(edge, last_s):
        on = [i for i, road, _ in rows if road == edge]
        return np.mean([i["estimated_stiffness_ratio"] for i in on[-round(last_s / env.dt_s) :]])

    dry, wet = mean_estimate("e0", 5.0), mean_estimate("e2", 10.0)
    assert wet < dry - 0.05  # the estimate follows the friction down ...
    assert rows[-1][0]["estimated_stiffness_ratio"] > wet + 0.03  # ... and back up on dry
    truth = [i["true_stiffness_ratio"] for i, road, _ in rows if road == "e2"][-1]
    assert truth is not None and truth < 0.95
    # back up by as much as the truth: on the dry curve e3 the weave and the curve use about
    # half the grip and the truth climbs only ≈ 0.03 above the wet straight; on the dry
    # straight e4 it climbs ≈ 0.13
    assert rows[-1][1] == "e4"
    truth_climb = rows[-1][0]["true_stiffness_ratio"] - truth
    assert truth_climb > 0.1
    assert rows[-1][0]["estimated_stiffness_ratio"] - wet > 0.75 * truth_climb


@pytest.fixture(scope="module")
def own_network(tmp_path_factory):
    """A small network of one's own: lane 0 of e0 wet, lanes 1-2 dry, e1 (a curve) snow."""
    spec = NetworkSpec(
        sections=((300.0, 0.0), (300.0, 1 / 300)), surfaces=(("wet", "dry", "dry"), "snow")
    )
    return build_network(spec, tmp_path_factory.mktemp("net"), "own")


def test_lane_friction_written_in_a_users_network_is_honoured(make_env, own_network):
    net, rou = own_network
    env = make_env(net_file=net, route_file=rou, vehicles=5, start_m=280.1)
    _, info = env.reset(seed=0, options={"lane_index": 0})
    assert (info["lane_id"], info["mu"], info["surface"]) == ("e0_0", 0.5, "net μ=0.50")
    _, info = env.reset(seed=0, options={"lane_index": 1})
    assert (info["lane_id"], info["mu"]) == ("e0_1", 0.85)
    seen, per_sample = set(), []
    for _ in range(100):  # across the junction into the snowy curve
        *_, info = env.step(np.zeros(1, dtype=np.float32))
        seen.add((info["edge_id"], info["mu"]))
        per_sample.append(env.ego.out[:, K.O_MU].copy())
    assert seen == {("e0", 0.85), ("e1", 0.3)}
    # the kernel's 1 ms samples switch once, inside the decision that crosses the junction
    mixed = [np.unique(mus).tolist() for mus in per_sample if len(np.unique(mus)) > 1]
    assert mixed == [[0.3, 0.85]]
    assert np.count_nonzero(np.diff(np.concatenate(per_sample))) == 1
    path = env.lane_paths[1]
    internal = [k for k, lane in enumerate(path.pieces) if lane.startswith(":")]
    assert internal and all(path.mu_lanes[k] == "e1_1" for k in internal)  # "entering"


def test_the_episode_is_truncated_at_the_end_of_the_route(make_env, own_network):
    net, rou = own_network
    env = make_env(net_file=net, route_file=rou, vehicles=5, start_m=250.0, duration_s=60.0)
    infos, term = drive(env, make_driver("model-based", env.dt_s))
    path = env.lane_paths[1]
    assert not term and infos[-1]["time_s"] < 20.0
    assert infos[-1]["end_reason"] == "route_end"
    assert all(i.get("end_reason") is None for i in infos[:-1])
    assert infos[-1]["s_m"] == pytest.approx(path.length_m - 2.1 - 5.0, abs=0.5)
    assert max(abs(i["lateral_offset_m"]) for i in infos) < 0.75  # through a 300 m curve


def test_junction_mu_sumo_reads_netconverts_interpolated_internal_lanes(make_env, own_network):
    net, rou = own_network
    env = make_env(net_file=net, route_file=rou, vehicles=0, junction_mu="sumo")
    env.reset(seed=0)
    path = env.lane_paths[0]
    internal = [lane for lane in path.pieces if lane.startswith(":")]
    assert internal and all(lane in path.mu_lanes for lane in internal)
    assert 0.3 < libsumo.lane.getFriction(internal[0]) < 0.5  # between wet and snow


def test_lane_path_geometry_is_left_positive_and_knows_its_lanes():
    arc = [(100.0 + 200.0 * np.sin(a), 200.0 - 200.0 * np.cos(a)) for a in np.linspace(0, 0.5, 21)]
    shapes = {"a_0": [(0.0, 0.0), (99.9, 0.0)], ":j_0_0": [(99.9, 0.0), (100.0, 0.0)], "b_0": arc}
    api = LaneApi(shape=shapes.__getitem__, width=lambda lane: 3.5, links=lambda lane: [])
    path = LanePath(["a_0", ":j_0_0", "b_0"], [0, 1, 1], ["a_0", "b_0", "b_0"], api)
    assert path.length_m == pytest.approx(200.0, abs=0.5)
    s, offset, heading = path.project(50.0, 1.0, 45.0)  # 1 m left of the straight
    assert (s, offset, heading) == pytest.approx((50.0, 1.0, 0.0))
    assert path.curvature_at(20.0) == pytest.approx(0.0)
    assert path.curvature_at(150.0) == pytest.approx(1 / 200, rel=0.02)  # the left curve
    assert [path.pieces[path.piece_index(v)] for v in (10.0, 99.95, 120.0)] == [
        "a_0", ":j_0_0", "b_0",
    ]  # fmt: skip
    assert path.piece_at(np.array([-5.0, 500.0])).tolist() == [0, 2]  # clamped


def test_shipped_network_matches_its_spec(tmp_path):
    spec = NetworkSpec()
    for path in write_plain_files(spec, tmp_path, "default"):
        assert path.read_text() == (NETWORK_DIR / path.name).read_text(), path.name
    lanes = {
        lane.get("id"): float(lane.get("friction", "1"))
        for lane in ET.parse(DEFAULT_NET_FILE).getroot().iter("lane")
    }
    for k, edge in enumerate(spec.edge_ids):
        for j, mu in enumerate(spec.lane_mu(k)):
            assert lanes[f"{edge}_{j}"] == mu
    assert spec.length_m >= 3000.0 and spec.lanes == 3
    assert any(c != 0 for _, c in spec.sections) and any(c == 0 for _, c in spec.sections)


# --------------------------------------------------------------------------- libsumo + TraCI
@pytest.mark.slow
def test_second_env_in_the_same_process_runs_through_traci_with_the_same_dynamics(make_env):
    first = make_env(vehicles=5)
    second = make_env(vehicles=5)
    a, _ = first.reset(seed=0)
    b, _ = second.reset(seed=0)
    assert (first.backend, second.backend) == ("libsumo", "traci")
    assert second.connection_label is not None and first.connection_label is None
    np.testing.assert_array_equal(a, b)
    action = np.array([0.05], dtype=np.float32)
    for _ in range(30):  # 0.6 s: three SUMO steps with traffic
        a = first.step(action)[0]
        b = second.step(action)[0]
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    first.close()
    third = make_env(vehicles=0)
    third.reset(seed=0)
    assert third.backend == "libsumo"  # freed by the first's close
    second.step(action)  # the TraCI env is untouched by the others
    second.close()
    assert second.backend is None
    with pytest.raises(ParameterError, match="reset"):
        second.step(action)


@pytest.mark.slow
def test_check_env_through_the_spec_in_a_fresh_process():
    code = (
        "import warnings; warnings.filterwarnings('ignore')\n"
        "import gymnasium as gym\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "env = gym.make('envs:sbw/Sumo-v0')\n"
        "check_env(env.unwrapped)\n"
        "env.close()\n"
        "print('passed')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().endswith("passed")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["gymnasium-sync", "sb3-dummy"])
def test_vector_envs_of_four_sumo_copies_step_100_times(kind):
    fns = [lambda: SbwSumoEnv(vehicles=3, duration_s=60.0) for _ in range(4)]
    if kind == "gymnasium-sync":
        vec = gym.vector.SyncVectorEnv(fns)
        vec.reset(seed=0)
    else:
        from stable_baselines3.common.vec_env import DummyVecEnv

        vec = DummyVecEnv(fns)
        vec.seed(0)
        vec.reset()
    try:
        for _ in range(100):
            obs = vec.step(np.zeros((4, 1), dtype=np.float32))[0]
        assert obs.shape == (4, 11) and np.isfinite(obs).all()
    finally:
        vec.close()


# --------------------------------------------------------------------------- bad input
def test_a_malformed_network_gives_a_clear_error_and_the_process_survives(tmp_path):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='x'/></net>")  # segfaults sumo and libsumo
    with pytest.raises(ConfigFileError, match=r"bad\.net\.xml") as err:
        SbwSumoEnv(net_file=bad, route_file=DEFAULT_ROUTE_FILE)
    assert "SUMO" in str(err.value) or "sumo" in str(err.value)
    cut = tmp_path / "cut.net.xml"
    cut.write_text(DEFAULT_NET_FILE.read_text()[:5000])
    with pytest.raises(ConfigFileError, match=r"cut\.net\.xml"):
        SbwSumoEnv(net_file=cut, route_file=DEFAULT_ROUTE_FILE)


def test_missing_or_wrong_files_name_the_file(tmp_path):
    with pytest.raises(ConfigFileError, match=r"nowhere\.net\.xml"):
        SbwSumoEnv(net_file=tmp_path / "nowhere.net.xml", route_file=DEFAULT_ROUTE_FILE)
    with pytest.raises(ConfigFileError, match=r"nowhere\.rou\.xml"):
        SbwSumoEnv(net_file=DEFAULT_NET_FILE, route_file=tmp_path / "nowhere.rou.xml")
    empty = tmp_path / "empty.rou.xml"
    empty.write_text("<routes/>")
    with pytest.raises(ConfigFileError, match=r"empty\.rou\.xml.*route"):
        SbwSumoEnv(net_file=DEFAULT_NET_FILE, route_file=empty)
    unknown = tmp_path / "unknown.rou.xml"
    unknown.write_text('<routes><route id="r" edges="e0 nowhere"/></routes>')
    with pytest.raises(ConfigFileError, match=r"unknown\.rou\.xml"):
        SbwSumoEnv(net_file=DEFAULT_NET_FILE, route_file=unknown)
    with pytest.raises(ParameterError, match="route_file"):
        SbwSumoEnv(net_file=DEFAULT_NET_FILE)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"surfaces": ["dry", "wet"]}, "surfaces"),
        ({"surfaces": "mud"}, "surface"),
        ({"surfaces": ["dry"] * 6 + ["tarmac"]}, r"surfaces\[6\]"),
        ({"traffic_step_s": 0.05}, "traffic_step_s"),
        ({"junction_mu": "average"}, "junction_mu"),
        ({"vehicles": -1}, "vehicles"),
        ({"speed_kph": np.nan}, "speed_kph"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_parameters_raise(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        SbwSumoEnv(**kwargs)


def test_bad_actions_raise_and_the_env_stays_usable_after_reset(make_env):
    env = make_env(vehicles=5)
    for action in (np.array([np.nan]), np.array([np.inf]), np.zeros(2), "left"):
        env.reset(seed=0)
        with pytest.raises(ParameterError, match="action"):
            env.step(action)
        env.reset(seed=0)
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
        assert np.isfinite(obs).all()


def test_bad_reset_options_raise(make_env):
    env = make_env(vehicles=0)
    for options, field in [
        ({"speed": 50}, "options"),
        ({"speed_kph": -5}, "speed_kph"),
        ({"theta_init_rad": np.nan}, "theta_init_rad"),
        ({"lane_index": 3}, "lane_index"),
        ({"lane_index": 1.5}, "lane_index"),
    ]:
        with pytest.raises(ParameterError, match=field):
            env.reset(seed=0, options=options)
    env.reset(seed=0)


def test_step_before_reset_is_an_error(make_env):
    with pytest.raises(ParameterError, match="reset"):
        make_env(vehicles=0).step(np.zeros(1))


def test_non_finite_values_never_reach_sumo(make_env):
    env = make_env(vehicles=0)
    env.reset(seed=0)
    with pytest.raises(SimulationError, match="not finite"):
        env._sumo.move_ego(float("nan"), 0.0, 0.0)
    libsumo.simulationStep()
    assert np.isfinite(libsumo.vehicle.getPosition(EGO_ID)).all()


# --------------------------------------------------------------------------- episode end
def test_leaving_the_road_terminates(make_env):
    env = make_env(vehicles=5)
    env.reset(seed=0)
    for _ in range(2000):
        _, reward, term, trunc, info = env.step(np.array([0.1], dtype=np.float32))
        if term or trunc:
            break
    assert term and info["off_road"] and not info["diverged"] and reward == 0.0


def test_a_collision_terminates(make_env):
    # a car stopped 70 m ahead in the ego's lane, and a cruise control that cannot brake
    env = make_env(vehicles=0, cruise=CruiseParams(max_decel_mps2=0.01))
    obs, info = env.reset(seed=0)
    ahead = env.start_m + 70.0
    libsumo.vehicle.add("blocker", env.route_id, departLane="1", departPos=str(ahead))
    driver = make_driver("model-based", env.dt_s)
    driver.reset(0)
    for k in range(500):
        obs, reward, term, trunc, info = env.step(
            to_action(driver.act(obs, info), env.max_torque_nm)
        )
        if k == 5:
            libsumo.vehicle.setSpeed("blocker", 0.0)
        if term or trunc:
            break
    assert term and info["collided"] and not info["off_road"] and reward == 0.0
    assert ahead - 30.0 < info["s_m"] < ahead  # the ego's front reaches the blocker's back


def test_render_gives_an_rgb_image_with_the_ego_and_the_traffic(make_env):
    env = make_env(render_mode="rgb_array", vehicles=50)
    env.reset(seed=0)
    for _ in range(25):
        env.step(np.zeros(1, dtype=np.float32))
    img = env.render()
    assert img is not None and img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 5  # not a blank frame
    red = (img[:, :, 0] > 180) & (img[:, :, 1] < 80) & (img[:, :, 2] < 80)
    cyan = (img[:, :, 0] < 80) & (img[:, :, 1] > 150) & (img[:, :, 2] > 150)
    assert red.sum() > 5 and cyan.sum() > 5


def test_benchmark_reports_a_real_time_factor():
    assert sumo_env_rtf(duration_s=1.0, vehicles=5) > 1.0
