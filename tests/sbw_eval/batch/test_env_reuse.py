"""A run on the env kept from the last run gives what a run on a fresh env gives, exactly."""

import math
from pathlib import Path

import numpy as np
import pytest
from pandas.testing import assert_frame_equal

from sbw_eval.batch import runner
from sbw_eval.metrics.segments import score_segments
from scenarios.schema import load_scenario
from scenarios.sweep import substitute

CATALOGUE = Path(__file__).resolve().parents[3] / "scenarios" / "catalogue"


def _scenario(name, duration_s, **changes):
    return substitute(load_scenario(CATALOGUE / name), duration_s=duration_s, **changes)


# every kind of own-road run a reused env must not tell apart from a fresh one: drivers that
# hold, let go of (hand damping 0) or ramp the wheel, random sensor faults (a stream seeded per
# episode), a rack disturbance (gravel: seeded; curb: strikes), mixed surfaces, a speed profile,
# a divergence, a run whose rack loop holds the update
CASES = [
    pytest.param(
        "road_surface.toml", 1.5, {"surface": s, "driver": d, "faults": f}, id=f"{s}-{d}-{f}"
    )
    for s, d, f in (
        ("dry", "model-based", "nominal"),
        ("gravel", "model-based", "noisy_sensor"),
        ("curb", "hands-off", "nominal"),
        ("wet", "transition", "dropout_sensor"),
        ("ice", "step", "stuck_sensor"),
    )
] + [
    pytest.param(name, 2.0, {}, id=name.removesuffix(".toml"))
    for name in (
        "road_dry_wet_dry.toml",
        "sim_return_80.toml",
        "sim_friction_step.toml",
        "diverge_torque_step.toml",
        "vt6_dry_return_25.toml",
    )
]  # fmt: skip


def _drive(scenario):
    history, end = runner.drive_episode(scenario, "r")
    end.pop("drive_cpu_s")
    return history, end, runner.kept_env()


def _assert_same(fresh, reused):
    (h0, end0, _), (h1, end1, _) = fresh, reused
    assert end0.keys() == end1.keys()
    for key, value in end0.items():  # NaN (no divergence) equal to NaN
        other = end1[key]
        same = isinstance(value, float) and math.isnan(value) and math.isnan(other)
        assert same or value == other, key
    assert_frame_equal(h0.steps, h1.steps, check_exact=True)
    np.testing.assert_array_equal(np.asarray(h0.samples), np.asarray(h1.samples), strict=True)
    assert (h0.meta, h0.extra) == (h1.meta, h1.extra)
    assert (h0.samples_per_step, h0.sample_time_s) == (h1.samples_per_step, h1.sample_time_s)
    assert h0.hand_wheel_inertia_kgm2 == h1.hand_wheel_inertia_kgm2
    assert_frame_equal(score_segments(h0), score_segments(h1), check_exact=True)


@pytest.mark.parametrize(("name", "duration_s", "changes"), CASES)
def test_a_run_on_a_reused_env_equals_one_on_a_fresh_env(name, duration_s, changes):
    scenario = _scenario(name, duration_s, seed=3, **changes)
    runner.release_env()
    fresh = _drive(scenario)  # built for it, then kept
    other = _drive(substitute(scenario, seed=4))  # the kept env, left after another episode
    reused = _drive(scenario)
    assert fresh[2] is other[2] is reused[2]  # one env, reused twice
    _assert_same(fresh, reused)
    runner.release_env()
    again = _drive(scenario)  # a fresh env once more: nothing of the others carried over
    assert again[2] is not fresh[2]
    _assert_same(fresh, again)


def test_only_runs_of_the_same_kind_share_an_env():
    unfilled = _scenario("road_surface.toml", 0.2)
    base = substitute(unfilled, surface="dry")
    key = runner.reuse_key(base)
    assert key is not None and runner.reuse_key(substitute(base, seed=9)) == key
    assert runner.reuse_key(substitute(base, max_wall_s=5.0)) == key
    for changed in (
        substitute(unfilled, surface="wet"),
        substitute(base, speed_kph=60.0),
        substitute(base, controller="rack-force"),
        substitute(base, driver="hands-off"),
        substitute(base, faults="noisy_sensor"),
        substitute(base, duration_s=0.3),
    ):
        assert runner.reuse_key(changed) not in (None, key)
    plugin = base.model_copy(update={"controller": "my_package.feel:Mine"})
    assert runner.reuse_key(plugin) is None
    highway = _scenario("highway_surface.toml", 0.2, surface="dry")
    assert runner.reuse_key(highway) is None
    runner.release_env()
    runner.drive_episode(base, "a")
    first = runner.kept_env()
    runner.drive_episode(substitute(unfilled, surface="wet"), "b")  # another kind: a new env
    assert runner.kept_env() is not first
    runner.release_env()
    assert runner.kept_env() is None


def test_an_episode_that_raises_lets_its_env_go(monkeypatch):
    scenario = _scenario("road_surface.toml", 0.2, surface="dry")
    runner.release_env()
    runner.drive_episode(scenario, "a")
    kept = runner.kept_env()
    closed = []
    monkeypatch.setattr(kept, "close", lambda: closed.append(True))

    def fail(*args, **kwargs):
        raise RuntimeError("a step failed")

    monkeypatch.setattr(kept, "step", fail)
    with pytest.raises(RuntimeError, match="a step failed"):
        runner.drive_episode(scenario, "b")
    assert runner.kept_env() is None and closed == [True]
    runner.drive_episode(scenario, "c")  # a fresh env again
    assert runner.kept_env() is not kept
    runner.release_env()


def test_two_threads_never_share_a_kept_env():
    import threading

    scenario = _scenario("road_surface.toml", 0.2, surface="dry")
    runner.release_env()
    runner.drive_episode(scenario, "a")
    mine, theirs = runner.kept_env(), []

    def other():
        theirs.append(runner.kept_env())
        runner.drive_episode(scenario, "b")
        theirs.append(runner.kept_env())
        runner.release_env()

    thread = threading.Thread(target=other)
    thread.start()
    thread.join()
    assert theirs[0] is None and theirs[1] is not None and theirs[1] is not mine
    assert runner.kept_env() is mine
    runner.release_env()
