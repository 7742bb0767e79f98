"""The ego's compiled glue: buffers reused, the running truth equal to the deque version."""

from collections import deque

import numpy as np
import pytest

from envs.ego import (
    N_PREFILTER_TRUTH,
    RunningTruth,
    SbwEgo,
    _regression_sums,
    _solve_3,
    _solve_ratio,
    _symmetric_eigenvalues_3,
    front_axle_arc_m,
)
from envs.road_env import SbwRoadEnv
from sbw_eval.stack import kernel as K
from sbw_eval.stack.truth import (
    DEFAULT_SIGN_DEADBAND_RAD_S,
    DEFAULT_STICK_BAND_RAD_S,
    MAX_CONDITION,
)


class _DequeTruth:
    """The former implementation: a deque of per-step sums, NumPy in place."""

    def __init__(self, window_steps: int, min_excitation: float) -> None:
        self.window_steps, self.min_excitation = window_steps, min_excitation
        self.parts: deque = deque()
        self.a, self.c, self.theta2, self.count = np.zeros((3, 3)), np.zeros(3), 0.0, 0
        self.pf, self.pole = np.zeros(N_PREFILTER_TRUTH), np.exp(-2.0 * np.pi * 5.0 * 1e-3)

    def add(self, out: np.ndarray) -> None:
        a, c = np.empty((3, 3)), np.empty(3)
        t2 = _regression_sums(out[:, K.O_RK_LOAD], out[:, K.O_RK_DYN], out[:, K.O_RK_OMEGA],
                              out[:, K.O_KBAR], DEFAULT_SIGN_DEADBAND_RAD_S,
                              DEFAULT_STICK_BAND_RAD_S, self.pole, self.pf, a, c)  # fmt: skip
        self.parts.append((a, c, t2, out.shape[0]))
        self.a += a
        self.c += c
        self.theta2 += t2
        self.count += out.shape[0]
        if len(self.parts) > self.window_steps:
            a0, c0, t0, n0 = self.parts.popleft()
            self.a -= a0
            self.c -= c0
            self.theta2 -= t0
            self.count -= n0

    def value(self) -> float | None:
        if len(self.parts) < self.window_steps:
            return None
        if np.sqrt(max(self.theta2, 0.0) / self.count) < self.min_excitation:
            return None
        ratio = _solve_ratio(self.a, self.c, MAX_CONDITION)
        return None if np.isnan(ratio) else float(ratio)


def test_running_truth_is_the_deque_version_bit_for_bit():
    rng = np.random.default_rng(7)
    new, old = RunningTruth(25, 0.002), _DequeTruth(25, 0.002)
    out = np.zeros((20, K.N_OUT))
    seen = 0
    for k in range(400):  # the ring wraps around many times; quiet stretches give None
        amp = 0.0005 if 150 <= k < 200 else 0.05
        phase = 0.3 * k + np.arange(20) * 0.015
        out[:, K.O_RK] = amp * np.sin(phase)
        out[:, K.O_RK_OMEGA] = amp * 20.0 * np.cos(phase) + rng.normal(0, 1e-3, 20)
        out[:, K.O_KBAR] = 400.0 + rng.normal(0, 5.0, 20)
        out[:, K.O_RK_LOAD] = 0.8 * out[:, K.O_KBAR] * out[:, K.O_RK] + rng.normal(0, 0.05, 20)
        out[:, K.O_RK_DYN] = out[:, K.O_RK]  # the truth's column: the load dynamics' steer
        new.add(out)
        old.add(out)
        assert new.value() == old.value(), k
        assert np.array_equal(new.a, old.a) and new.theta2 == old.theta2 and new.count == old.count
        seen += new.value() is not None
    assert 100 < seen < 400


def test_kernel_buffers_are_allocated_once_and_mu_written_in_place():
    env = SbwRoadEnv(duration_s=2.0)
    ego: SbwEgo = env.ego
    buffers = tuple(ego._arrays)
    action = np.array([0.05], dtype=np.float32)
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(5):
            env.step(action)
    assert all(a is b for a, b in zip(ego._arrays, buffers, strict=True))
    assert np.shares_memory(ego.mu_column, ego._arrays.inputs)
    assert np.all(ego._arrays.inputs[0, :, K.I_MU] == env.road.segment_mu[0])
    first = env.step(action)[0]
    assert first is not env.step(action)[0]  # every observation is a new array


def test_front_axle_helper_is_the_running_sum():
    speeds = np.array([10.0, 10.5, 11.0, 0.0])
    out = np.empty(4)
    front_axle_arc_m(3.0, speeds, 1e-3, out)
    travel = np.concatenate(([0.0], np.cumsum(speeds[:-1]))) * 1e-3
    assert np.array_equal(out, 3.0 + travel)


@pytest.mark.parametrize("bad", [np.array([np.nan], dtype=np.float32), np.array([np.inf])])
def test_fast_action_path_still_rejects_non_finite(bad):
    from sbw_eval.errors import ParameterError

    env = SbwRoadEnv(duration_s=1.0)
    env.reset(seed=0)
    with pytest.raises(ParameterError, match="action"):
        env.step(bad)


def _random_normal_matrix(rng: np.random.Generator, condition: float) -> np.ndarray:
    """A symmetric positive definite 3×3 of the given scaled condition, badly scaled."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    lam = np.array([1.0, condition ** rng.uniform(0.0, 1.0), condition]) / condition
    b = (q * lam) @ q.T
    scale = 10.0 ** rng.uniform(-4.0, 4.0, 3)
    return (b + b.T) / 2.0 * np.outer(scale, scale)


@pytest.mark.parametrize("log_condition", [0.0, 2.0, 4.0, 5.5, 6.5, 8.0, 12.0])
def test_the_written_out_3x3_eigenvalues_and_solve_agree_with_lapack(log_condition):
    rng = np.random.default_rng(int(log_condition * 10))
    for _ in range(300):
        a = _random_normal_matrix(rng, 10.0**log_condition)
        c = rng.normal(size=3) * np.sqrt(np.diag(a))
        d = np.sqrt(np.diag(a))
        scaled = a / np.outer(d, d)
        want_eig = np.sort(np.linalg.eigvalsh(scaled))
        got_eig = np.empty(3)
        _symmetric_eigenvalues_3(scaled, got_eig)
        assert np.allclose(np.sort(got_eig), want_eig, rtol=0.0, atol=1e-14 * want_eig[-1])
        got_x, want_x = np.empty(3), np.linalg.solve(a, c)
        _solve_3(a, c, got_x)
        condition = np.linalg.cond(scaled)
        assert np.allclose(
            got_x * d, want_x * d, rtol=0.0, atol=1e-14 * condition * np.abs(want_x * d).max()
        )
        # the solve/hold decision of the former numpy.linalg version, away from its edge
        eig = np.abs(want_eig)
        hold = eig.min() <= 0.0 or eig.max() / eig.min() > MAX_CONDITION
        ratio = _solve_ratio(a, c, MAX_CONDITION)
        if abs(np.log(condition / MAX_CONDITION)) > 1e-6:
            assert np.isnan(ratio) == hold
        if not hold:
            assert abs(ratio - want_x[2]) <= 1e-14 * condition * np.abs(want_x * d).max() / d[2]


def test_a_well_conditioned_ratio_is_lapacks_to_1e_12():
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = _random_normal_matrix(rng, 10.0 ** rng.uniform(0.0, 2.0))
        c = rng.normal(size=3) * np.sqrt(np.diag(a))
        want = np.linalg.solve(a, c)[2]
        assert abs(_solve_ratio(a, c, MAX_CONDITION) - want) <= 1e-12 * abs(want)


def test_a_singular_normal_matrix_is_held():
    h = np.array([[1.0, 0.5, 2.0], [2.0, 1.0, 4.0], [-1.0, -0.5, -2.0]])  # rank 1
    a = h.T @ h
    assert np.isnan(_solve_ratio(a, np.ones(3), MAX_CONDITION))
    assert np.isnan(_solve_ratio(np.zeros((3, 3)), np.zeros(3), MAX_CONDITION))
