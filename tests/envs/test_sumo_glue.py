"""The compiled per-decision glue of ``sbw/Sumo-v0`` gives the numbers of the lookups it fuses.

:meth:`LanePathSet.place` and :func:`front_axle_inputs` replace, inside the
step, a chain of :class:`LanePath` lookups and NumPy calls; these tests check
them against that chain value for value (``==``, not approximately) on lane
paths built without SUMO.
"""

import math

import numpy as np
import pytest

from envs.ego import observation_vector, wrap_angle
from envs.longitudinal import speed_profile
from envs.observation import N_OBS
from envs.sumo_net import (
    N_PLACE,
    NO_CURVATURE,
    OBS_BOUNDS,
    OBSERVED,
    PL_CURV_0,
    PL_CURV_1,
    PL_CURV_2,
    PL_FRONT_LANE,
    PL_FRONT_PIECE,
    PL_HALF_WIDTH,
    PL_HEADING_ERR,
    PL_LANE,
    PL_LANE_PIECE,
    PL_OFFSET,
    PL_OUTSIDE,
    PL_PSI,
    PL_S,
    PL_S_FRONT,
    PL_X,
    PL_Y,
    POSE_NOT_FINITE,
    LaneApi,
    LanePath,
    LanePathSet,
    _wrap_angle,
    front_axle_inputs,
    place_and_observe,
)
from sbw_eval.stack import kernel as K
from sbw_eval.stack.vehicle import N_STATE, S_PSI, S_X, S_Y

FRONT_M = 1.2


def _paths():
    """Three parallel lanes 3.5 m apart: 80 m straight, a junction piece, a left arc (R 150 m)."""
    paths = []
    for j in range(3):
        y0 = 3.5 * j
        r = 150.0 - y0
        arc = [(80.1 + r * np.sin(a), 150.0 - r * np.cos(a)) for a in np.linspace(0, 0.6, 31)]
        shapes = {
            f"a_{j}": [(0.0, y0), (80.0, y0)],
            f":j_0_{j}": [(80.0, y0), (80.1, y0)],
            f"b_{j}": arc,
        }
        api = LaneApi(
            shape=shapes.__getitem__,
            width=lambda lane: 3.25 if lane.startswith(":") else 3.5,
            links=lambda lane: [],
        )
        pieces = [f"a_{j}", f":j_0_{j}", f"b_{j}"]
        paths.append(LanePath(pieces, [0, 1, 1], [f"a_{j}", f"b_{j}", f"b_{j}"], api))
    return paths


def _former_place(paths, path_set, x, y, psi, speed, hints, found):
    """What the step computed in Python before the lookups were fused."""
    best, best_front, outside = path_set.locate(x, y, psi, FRONT_M, hints, found)
    s_m, offset_m, path_psi = found[best].tolist()
    s_f, _, hdg_f = found[best_front].tolist()
    s_front = s_f + FRONT_M * math.cos(psi - hdg_f)
    path, front = paths[best], paths[best_front]
    return {
        PL_X: x, PL_Y: y, PL_PSI: psi, PL_LANE: best, PL_FRONT_LANE: best_front, PL_S: s_m,
        PL_OFFSET: offset_m, PL_HEADING_ERR: wrap_angle(psi - path_psi), PL_S_FRONT: s_front,
        PL_OUTSIDE: outside, PL_LANE_PIECE: path.piece_index(s_m),
        PL_FRONT_PIECE: front.piece_index(s_front), PL_HALF_WIDTH: 0.5 * path.width_at(s_m),
        PL_CURV_0: path.curvature_at(s_m), PL_CURV_1: path.curvature_at(s_m + speed),
        PL_CURV_2: path.curvature_at(s_m + 2 * speed),
    }  # fmt: skip


def test_place_is_the_former_chain_of_lookups_value_for_value():
    paths = _paths()
    path_set = LanePathSet(paths)
    rng = np.random.default_rng(3)
    hints_old = np.full(3, 5.0)
    hints_new = hints_old.copy()
    found_old, found_new = np.zeros((3, 3)), np.zeros((3, 3))
    out = np.zeros(N_PLACE)
    s_car, lanes_seen, pieces_seen = 5.0, set(), set()
    while s_car < 150.0:  # along the route, across lanes, beyond its edge now and then
        s_car += rng.uniform(0.0, 0.9)
        lateral = rng.uniform(-3.0, 10.5)
        psi = rng.normal(0.0, 0.3) + (0.0 if s_car < 80.0 else (s_car - 80.0) / 150.0)
        k = int(s_car / 0.5)
        x = paths[0].x[k] - lateral * np.sin(paths[0].psi[k])
        y = paths[0].y[k] + lateral * np.cos(paths[0].psi[k])
        speed = float(rng.choice([0.0, rng.uniform(0.0, 40.0), 1e3]))
        want = _former_place(paths, path_set, x, y, psi, speed, hints_old, found_old)
        assert path_set.place(x, y, psi, FRONT_M, speed, hints_new, found_new, out)
        got = dict(enumerate(out.tolist()))
        assert got == {i: float(v) for i, v in want.items()}
        assert hints_new.tolist() == hints_old.tolist()
        lanes_seen.add(want[PL_LANE])
        pieces_seen.add(want[PL_FRONT_PIECE])
    assert lanes_seen == {0, 1, 2} and pieces_seen == {0, 1, 2}


def test_place_and_observe_is_place_then_the_observation():
    paths = _paths()
    path_set = LanePathSet(paths)
    state = np.zeros(N_STATE)
    state[S_X], state[S_Y], state[S_PSI] = 40.0, 3.9, 0.05
    last = np.linspace(-2.0, 2.0, K.N_OUT)
    hints, found = np.full(3, 40.0), np.zeros((3, 3))
    out, obs = np.zeros(N_PLACE), np.zeros(N_OBS, dtype=np.float32)
    args = (hints, found, path_set.sizes, path_set.length_m, path_set.geometry,
            path_set.piece_table, out, OBS_BOUNDS, obs)  # fmt: skip
    assert place_and_observe(state, last, 20.0, FRONT_M, *args) == OBSERVED
    place = np.zeros(N_PLACE)
    path_set.place(40.0, 3.9, 0.05, FRONT_M, 20.0, np.full(3, 40.0), np.zeros((3, 3)), place)
    assert out.tolist() == place.tolist()
    want = np.zeros(N_OBS, dtype=np.float32)
    observation_vector(
        last, 20.0, place[PL_OFFSET], place[PL_HEADING_ERR], place[PL_CURV_0], place[PL_CURV_1],
        place[PL_CURV_2], OBS_BOUNDS[0], OBS_BOUNDS[1], want,
    )  # fmt: skip
    assert obs.tobytes() == want.tobytes()
    # a NaN speed: placed, no curvature ahead; a pose that is not finite: nothing done
    obs[:] = 7.0
    assert place_and_observe(state, last, float("nan"), FRONT_M, *args) == NO_CURVATURE
    assert np.all(obs == 7.0) and out[PL_S] == place[PL_S]
    state[S_Y] = np.inf
    out[:] = -1.0
    assert place_and_observe(state, last, 20.0, FRONT_M, *args) == POSE_NOT_FINITE
    assert np.all(out == -1.0) and np.all(obs == 7.0)
    with pytest.raises(ValueError):  # what LanePath.curvature_at does with the NaN
        paths[0].curvature_at(float("nan"))


@pytest.mark.parametrize(
    ("speed", "accel"),
    [(22.0, 0.3), (22.0, -1.5), (0.01, -8.0), (0.0, -8.0), (0.0, 0.0), (60.0, 1.5),
     (float("nan"), 0.0), (22.0, float("nan"))],
)  # fmt: skip
def test_front_axle_inputs_are_the_speed_profile_and_its_pieces(speed, accel):
    paths = _paths()
    offsets = 1e-3 * np.arange(20)
    inputs = np.full((1, 20, K.N_IN), -9.0)
    speed_col, mu_col = inputs[0, :, K.I_SPEED], inputs[0, :, K.I_MU]
    for s0 in (10.0, 79.5, 80.09, 200.0, -3.0):
        for path in paths:
            want_pieces = np.zeros(20, dtype=np.int64)
            want_speeds = speed_profile(speed, accel, offsets)
            first, last = path.front_axle_pieces(s0, want_speeds, 1e-3, want_pieces)
            pieces = np.zeros(20, dtype=np.int64)
            mu_col[:] = -9.0
            done = front_axle_inputs(
                speed, accel, offsets, s0, 1e-3, path.piece_start_m, path.piece_index(s0), 0.5,
                speed_col, mu_col, pieces,
            )  # fmt: skip
            assert speed_col.tobytes() == want_speeds.tobytes()
            assert pieces.tolist() == want_pieces.tolist()
            assert done == (first == last == path.piece_index(s0))
            assert np.all(mu_col == (0.5 if done else -9.0))


def test_the_compiled_wrap_is_the_python_one_bit_for_bit():
    rng = np.random.default_rng(11)
    values = [0.0, -0.0, np.pi, -np.pi, 2 * np.pi, -2 * np.pi, 3 * np.pi, 1e-300, -1e-300,
              np.nextafter(np.pi, 4.0), np.nextafter(-np.pi, -4.0), 1e6, -1e6]  # fmt: skip
    values += rng.uniform(-20.0, 20.0, 2000).tolist() + rng.normal(0.0, 1e-3, 200).tolist()
    for v in values:
        assert math.copysign(1.0, _wrap_angle(v)) == math.copysign(1.0, wrap_angle(v))
        assert _wrap_angle(v) == wrap_angle(v), v


@pytest.fixture
def sumo_env():
    from envs.sumo_env import SbwSumoEnv

    env = SbwSumoEnv(vehicles=10, duration_s=30.0, start_m=570.0)  # 30 m before a junction
    try:
        yield env
    finally:
        env.close()


def test_a_step_gives_what_the_reset_path_computes_from_the_same_place(sumo_env):
    """The fused observation and info of ``step`` are those of the methods ``reset`` uses."""
    env = sumo_env
    env.reset(seed=2)
    action = np.array([0.02], dtype=np.float32)
    lanes = set()
    for _ in range(150):  # across traffic ticks and the junction
        obs, _, term, trunc, info = env.step(action)
        assert not (term or trunc)
        assert obs.tobytes() == env._observation().tobytes()
        again = env._info()
        assert list(info)[: len(again)] == list(again)
        assert {k: info[k] for k in again} == again
        lanes.add(info["lane_id"].split("_")[0])
    assert lanes == {"e0", ":n1", "e1"}


def test_a_pose_that_is_not_finite_is_an_error_and_never_reaches_sumo(sumo_env):
    from envs.sumo_env import EGO_ID, _libsumo
    from sbw_eval.errors import SimulationError

    env = sumo_env
    env.reset(seed=0)
    env.ego._arrays.state[0, K.K_VEH + S_X] = np.nan
    with pytest.raises(SimulationError, match="pose is not finite"):
        for _ in range(env._steps_per_tick):
            env.step(np.zeros(1, dtype=np.float32))
    assert np.isfinite(_libsumo().vehicle.getPosition(EGO_ID)).all()
