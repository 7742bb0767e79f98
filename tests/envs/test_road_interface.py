"""The road interface: one polyline projection, explicit edge handling, three implementers."""

import gymnasium as gym
import highway_env  # noqa: F401  (registers the ids)
import numpy as np
import pytest

from envs.highway import SteerByWire
from envs.highway_plan import Blend, PlanReference
from envs.projection import project_polyline, tangents
from envs.road import RoadPath
from envs.road_geometry import Road, RoadSpec
from envs.sumo_net import LaneApi, LanePath
from envs.template import SbwEnvBase
from sbw_eval.errors import SimulationError

STEP = 0.5


def _line(n=41, heading=0.3):
    s = np.arange(n) * STEP
    psi = np.full(n, heading)
    cos, sin = tangents(psi)
    return s, s * np.cos(heading), s * np.sin(heading), psi, cos, sin


def _project(x, y, hint, clamp, line=None):
    s, xs, ys, psi, cos, sin = line if line is not None else _line()
    return project_polyline(x, y, hint, s, xs, ys, psi, cos, sin, STEP, 5.0, clamp)


def test_a_point_beside_a_straight_polyline_projects_to_its_station_and_offset():
    h = 0.3
    left = np.array([-np.sin(h), np.cos(h)])
    x, y = 7.3 * np.array([np.cos(h), np.sin(h)]) + 1.25 * left
    for clamp in (False, True):
        s, offset, heading = _project(x, y, 6.0, clamp)
        assert (s, offset, heading) == pytest.approx((7.3, 1.25, h))


def test_beyond_the_end_raise_refuses_and_clamp_extrapolates_on_the_last_samples():
    line = _line()
    end = float(line[0][-1])
    x, y = (end + 30.0) * np.cos(0.3), (end + 30.0) * np.sin(0.3)
    with pytest.raises(ValueError, match="no polyline sample"):
        _project(x, y, end + 30.0, False, line)
    station, offset, _ = _project(x, y, end + 30.0, True, line)
    assert station == pytest.approx(end + 30.0) and offset == pytest.approx(0.0, abs=1e-9)
    station, _, _ = _project(-20.0 * np.cos(0.3), -20.0 * np.sin(0.3), -20.0, True, line)
    assert station == pytest.approx(-20.0)  # before the start too
    with pytest.raises(ValueError, match="not finite"):
        _project(1.0, 1.0, float("nan"), True, line)


def test_within_the_window_both_edge_behaviours_give_the_same_bits():
    line = _line()
    rng = np.random.default_rng(3)
    for x, y in rng.uniform(0.0, 15.0, size=(20, 2)):
        hint = float(np.hypot(x, y))
        a = _project(float(x), float(y), hint, False, line)
        b = _project(float(x), float(y), hint, True, line)
        assert a == b


def test_the_own_road_raises_at_its_end_and_is_a_road_path():
    road = Road(RoadSpec())
    assert isinstance(road, RoadPath)
    assert road.mu_at(1.0) == road.segment_mu_of(0)
    with pytest.raises(ValueError, match="no polyline sample"):
        road.project(0.0, 0.0, road.length_m + 100.0)


def test_a_sumo_lane_path_clamps_at_its_end_and_reads_mu_from_the_simulation():
    shapes = {"a_0": [(0.0, 0.0), (50.0, 0.0)], "b_0": [(50.0, 0.0), (100.0, 0.0)]}
    api = LaneApi(shape=shapes.__getitem__, width=lambda lane: 3.5, links=lambda lane: [])
    path = LanePath(["a_0", "b_0"], [0, 1], ["a_0", "b_0"], api)
    assert isinstance(path, RoadPath)
    station, offset, _ = path.project(110.0, -1.0, path.length_m)
    assert station == pytest.approx(110.0) and offset == pytest.approx(-1.0)
    with pytest.raises(SimulationError, match="no simulation"):
        path.mu_at(10.0)
    path.lane_mu = {"a_0": 0.85, "b_0": 0.3}.__getitem__
    assert (path.mu_at(10.0), path.mu_at(60.0)) == (0.85, 0.3)


def test_the_highway_lane_plan_is_a_road_path_in_the_iso_frame():
    env = SteerByWire(gym.make("highway-v0", config={"vehicles_count": 0}), speed_kph=80.0)
    env.reset(seed=0)
    ref = env.ref
    assert isinstance(ref, PlanReference) and isinstance(ref, RoadPath)
    x, y, _ = env.ego.pose
    station0, offset0, _ = ref.project(x, y, ref.s_m)
    station, offset, heading = ref.project(x, y + 0.5, ref.s_m)  # half a metre to the left
    assert offset == pytest.approx(-ref.lat_ref) == pytest.approx(offset0 + 0.5)
    assert station == pytest.approx(station0) and heading == pytest.approx(0.0, abs=1e-6)
    ref.project(x, y, ref.s_m)  # back where the car is
    info = env.step(np.zeros(1, dtype=np.float32))[4]
    assert abs(station - info["s_m"]) < 1.0
    assert ref.mu_at(info["s_m"]) == pytest.approx(0.85)  # dry before the wet patch
    assert ref.curvature_at(info["s_m"] + 10.0) == 0.0  # highway-v0 is straight
    env.close()


def test_a_kinked_join_blend_projects_with_the_shared_kernel():
    u = np.arange(0.0, 20.5, 0.5)
    pts = np.column_stack((u, 0.002 * u**2))  # a gentle curve, y down
    blend = Blend(3, pts)
    for x in np.arange(0.0, 10.0, 1.0):  # the car drives along it, 1 m to its left
        assert blend.locate(np.array([x, 0.002 * x**2 - 1.0])) is not None
    lat, heading = blend.locate(np.array([10.0, 0.2 - 1.0]))  # 1 m "up", highway-env's left
    assert lat == pytest.approx(-1.0, abs=0.01) and heading == pytest.approx(0.04, abs=0.01)
    assert blend.curvature_ahead(1.0) == pytest.approx(-0.004, rel=0.05)  # turning right (ISO)
    assert blend.locate(np.array([40.0, 3.2])) is None  # past its end: the lane again


def test_the_three_envs_share_the_template_step():
    from envs.road_env import SbwRoadEnv
    from envs.sumo_env import SbwSumoEnv

    for cls in (SbwRoadEnv, SbwSumoEnv, SteerByWire):
        assert issubclass(cls, SbwEnvBase) and cls.step is SbwEnvBase.step
