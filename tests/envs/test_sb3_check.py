"""Stable-Baselines3's environment checker accepts ``sbw/Road-v0`` without a warning."""

import warnings

import pytest
from stable_baselines3.common.env_checker import check_env

from envs.road_env import SbwRoadEnv


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_road_env_passes_the_sb3_checker_without_warnings(render_mode):
    env = SbwRoadEnv(duration_s=2.0, render_mode=render_mode)
    with warnings.catch_warnings():
        # every checker warning is a finding (e.g. an unnormalised action Box or a
        # float64 observation): turn them into failures
        warnings.simplefilter("error")
        check_env(env, warn=True)
    env.close()
