"""Scenario → environment adapters: network friction kept, paths relative to the file."""

import math
import shutil
from dataclasses import replace

import pytest

from drivers.catalogue import LEARNED_BUNDLE, make_driver
from sbw_eval.errors import ConfigFileError
from sbw_eval.stack.faults import Faults, SensorFault
from sbw_eval.stack.rack_loop import RackLoopDesign, analyze_rack_loop, schedule_rack_gains
from sbw_eval.stack.simulate import SbwConfig
from scenarios.adapters import ADAPTERS, hold_if_unstable, make_env
from scenarios.schema import load_scenario
from scenarios.sweep import load_sweep

SUMO = """name = "own_friction"
env = "sumo"
duration_s = 5.0
[speed]
kph = 60.0
[traffic]
vehicles = 0
"""


def test_one_adapter_per_env():
    assert sorted(ADAPTERS) == ["highway", "road", "sumo"]


@pytest.mark.parametrize(
    "segments, source",
    [
        ("", "network"),
        ('[[segments]]\nsurface = "network"\n', "network"),
        ('[[segments]]\nsurface = "wet"\n', "surfaces"),
    ],
    ids=["no-segments", "surface-network", "wet"],
)
def test_sumo_scenario_keeps_the_networks_friction(tmp_path, segments, source):
    path = tmp_path / "s.toml"
    path.write_text(SUMO + segments)
    env = make_env(load_scenario(path))
    try:
        assert env.friction_source == source
        assert (env.surfaces is None) == (source == "network")
    finally:
        env.close()


def test_network_on_one_edge_keeps_that_edge(tmp_path):
    probe = make_env(load_scenario(_write(tmp_path, SUMO)))
    edges = list(probe.route_edges)
    probe.close()
    text = SUMO + "".join(
        f'[[segments]]\nsurface = "{"network" if k == 1 else "dry"}"\n' for k in range(len(edges))
    )
    env = make_env(load_scenario(_write(tmp_path, text)))
    try:
        assert env.surfaces[1] is None and env.surfaces[0] is not None
        assert edges[1] in env.friction_source
    finally:
        env.close()


def test_network_surface_is_only_for_sumo(tmp_path):
    text = (
        'name = "r"\nenv = "road"\nduration_s = 2.0\n[speed]\nkph = 50.0\n'
        '[[segments]]\nlength_m = 100.0\nsurface = "network"\n'
    )
    with pytest.raises(ConfigFileError, match="only for env 'sumo'"):
        load_scenario(_write(tmp_path, text))
    with pytest.raises(ConfigFileError, match="at least one"):
        load_scenario(_write(tmp_path, 'name = "r"\nenv = "road"\nduration_s = 2.0\n'
                                      "[speed]\nkph = 50.0\n"))  # fmt: skip


def _write(tmp_path, text):
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_policy_paths_resolve_against_the_scenario_and_sweep_files(tmp_path, monkeypatch):
    shutil.copytree(LEARNED_BUNDLE, tmp_path / "models" / "mine")
    (tmp_path / "scen").mkdir()
    scenario = tmp_path / "scen" / "road.toml"
    scenario.write_text(
        'name = "r"\nenv = "road"\nduration_s = 2.0\n[speed]\nkph = 80.0\n'
        '[[segments]]\nlength_m = 1600.0\nsurface = "dry"\n'
        '[driver]\nname = "policy:../models/mine"\n'
    )
    (tmp_path / "sweeps").mkdir()
    sweep = tmp_path / "sweeps" / "s.toml"
    sweep.write_text(
        'name = "s"\nscenarios = ["../scen/road.toml"]\n'
        'drivers = ["policy:../models/mine", "learned"]\n'
    )
    monkeypatch.chdir(tmp_path / "sweeps")  # neither file's folder resolves the path by itself
    loaded = load_scenario(scenario)
    target = str((tmp_path / "models" / "mine").resolve())
    assert loaded.driver.name == f"policy:{target}"
    assert make_driver(loaded.driver.name).policy_record["normalisation"] == "vecnormalize"
    names = sorted(r.scenario.driver.name for r in load_sweep(sweep)[1])
    assert names == ["learned", f"policy:{target}"]


def _with_rack_sensor(config, period_samples, resolution_deg):
    fault = SensorFault(period_samples=period_samples, resolution_rad=math.radians(resolution_deg))
    return replace(config, faults=Faults(rack_sensor=fault))


def test_an_unstable_rack_loop_holds_the_update_before_the_run():
    """The verdict gates the update: a loop no schedule mends runs with ρ held at 1."""
    v = 20 / 3.6
    slow = schedule_rack_gains(_with_rack_sensor(SbwConfig(), 100, 0.2), v)  # 10 Hz
    assert analyze_rack_loop(RackLoopDesign.from_config(slow), v).verdict == "unstable"
    held = hold_if_unstable(slow, v, 2 * v)
    assert held.update.hold and not slow.update.hold
    assert replace(held, update=slow.update) == slow  # nothing else changes
    fast = _with_rack_sensor(SbwConfig(), 1, 0.05)
    assert hold_if_unstable(fast, 40 / 3.6, 80 / 3.6) is fast  # a stable loop runs as configured
    nominal = SbwConfig()  # the nominal sensor below 34 km/h is judged (and held) alike
    assert hold_if_unstable(nominal, v, 2 * v).update.hold
    assert hold_if_unstable(nominal, 40 / 3.6, 80 / 3.6) is nominal
    fixed = SbwConfig(controller="rack-force")  # no update to hold
    assert hold_if_unstable(_with_rack_sensor(fixed, 100, 0.2), v, v).update.hold is False


def test_a_scenario_with_an_unstable_rack_loop_is_held_by_its_adapter(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        'name = "slow_rack"\nenv = "road"\nduration_s = 2.0\n[speed]\nkph = 20.0\n'
        '[[segments]]\nlength_m = 100.0\nsurface = "dry"\n'
        "[faults.rack_sensor]\nsample_rate_hz = 10\nresolution_deg = 0.2\n"
    )
    env = make_env(load_scenario(path))
    try:
        assert env.unwrapped.ego.config.update.hold
    finally:
        env.close()
