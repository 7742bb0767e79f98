import glob
from pathlib import Path

import pytest

from sbw_eval.errors import ConfigFileError
from scenarios.schema import load_scenario, scenario_from_dict, scenario_to_toml
from scenarios.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[2]
CATALOGUE = sorted(glob.glob(str(ROOT / "scenarios" / "catalogue" / "*.toml")))
SWEEPS = sorted(glob.glob(str(ROOT / "scenarios" / "sweeps" / "*.toml")))

GOOD = """
name = "t"
env = "road"
duration_s = 5.0

[speed]
kph = 50.0

[[segments]]
length_m = 100.0
surface = "dry"
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("path", CATALOGUE, ids=lambda p: Path(p).stem)
def test_every_shipped_scenario_loads_and_round_trips(path):
    s = load_scenario(path)
    again = scenario_from_dict(__import__("tomllib").loads(scenario_to_toml(s)))
    assert again == s


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: Path(p).stem)
def test_every_shipped_sweep_expands(path):
    _, runs = load_sweep(path)
    assert runs and len({r.run_id for r in runs}) == len(runs)


def test_smoke_sweep_has_eight_runs_on_two_surfaces_two_controllers_two_envs():
    _, runs = load_sweep(ROOT / "scenarios" / "sweeps" / "smoke.toml")
    assert len(runs) >= 8
    assert {r.surface for r in runs} == {"dry", "wet"}
    assert {r.scenario.controller for r in runs} == {"proposed", "rack-force"}
    assert {r.scenario.env for r in runs} == {"road", "highway"}


def test_default_sweep_covers_every_surface_and_controller_and_three_envs():
    from sbw_eval.stack.kernel import CONTROLLERS
    from sbw_eval.surfaces import SURFACES

    _, runs = load_sweep(ROOT / "scenarios" / "sweeps" / "default.toml")
    assert set(SURFACES) <= {r.surface for r in runs}
    assert {"proposed", "rack-force", "position-error"} <= {r.scenario.controller for r in runs}
    assert {r.scenario.controller for r in runs} <= set(CONTROLLERS)
    assert {r.scenario.env for r in runs} == {"road", "highway", "sumo"}
    drivers = {r.scenario.driver.name for r in runs}
    assert {"model-based", "learned", "hands-off"} <= drivers  # scripted, model-based, learned
    learned = {r.scenario.env for r in runs if r.scenario.driver.name == "learned"}
    assert learned == {"road", "highway", "sumo"}


def test_run_ids_are_stable_and_change_with_the_scenario(tmp_path):
    a = load_sweep(ROOT / "scenarios" / "sweeps" / "smoke.toml")[1]
    b = load_sweep(ROOT / "scenarios" / "sweeps" / "smoke.toml")[1]
    assert [r.run_id for r in a] == [r.run_id for r in b]
    s1 = load_scenario(write(tmp_path, GOOD))
    s2 = load_scenario(write(tmp_path, GOOD.replace("kph = 50.0", "kph = 51.0"), "t.toml"))
    from scenarios.sweep import run_id_of

    assert run_id_of(s1, "dry") != run_id_of(s2, "dry")


BAD_SCENARIOS = [
    ("name = [", "malformed TOML"),
    (GOOD + "\ncolour = 'red'\n", "colour"),
    (GOOD.replace("duration_s = 5.0", "duration_s = 'long'"), "duration_s"),
    (GOOD.replace("duration_s = 5.0", "duration_s = -1.0"), "duration_s"),
    (GOOD.replace("duration_s = 5.0", "duration_s = 0.0"), "duration_s"),
    (GOOD.replace('surface = "dry"', 'surface = "lava"'), "surface"),
    (GOOD.replace('surface = "dry"', 'surface = "dry"\nmu = 0.0'), "mu"),
    (GOOD.replace('surface = "dry"', 'surface = "dry"\nmu = nan'), "mu"),
    (GOOD.replace('surface = "dry"', 'surface = "dry"\nmu = 2.0'), "mu"),
    (GOOD.replace('env = "road"', 'env = "moon"'), "env"),
    (GOOD.replace("kph = 50.0", "kph = 500.0"), "speed.kph"),
    (GOOD.replace("kph = 50.0", "profile = [[1.0, 40.0]]"), "profile"),
    (GOOD.replace("length_m = 100.0", "length_m = -5.0"), "length_m"),
    (GOOD.replace("length_m = 100.0\n", ""), "length_m"),
    (GOOD + '\ncontroller = "magic"\n', "controller"),
    (GOOD + '\n[driver]\nname = "robot"\n', "driver"),
    (GOOD + '\n[driver]\nname = "weave"\nparams = { amplitude_rad = 99.0 }\n', "amplitude_rad"),
    (GOOD + '\n[driver]\nname = "weave"\nparams = { wobble = 1.0 }\n', "wobble"),
    (GOOD + '\n[driver]\nname = "policy:/no/such/model.zip"\n', "policy"),
    (GOOD + "\n[traffic]\nvehicles = -3\n", "vehicles"),
    (GOOD + "\ndecision_hz = 3\n", "decision_hz"),
    (GOOD.replace("kph = 50.0", "profile = [[0.0, 40.0], [1e9, 50.0]]"), "profile"),
    (GOOD + '\n[network]\nnet_file = "x.net.xml"\n', "network"),
    (
        GOOD.replace('env = "road"', 'env = "sumo"').replace("length_m = 100.0\n", "")
        + '\n[network]\nnet_file = "nope.net.xml"\nroute_file = "r.rou.xml"\n',
        "nope.net.xml",
    ),
    (GOOD.replace('env = "road"', 'env = "highway"'), "road"),
    (GOOD.replace("seed", "x") + "\nseed = -1\n", "seed"),
]


@pytest.mark.parametrize("text, key", BAD_SCENARIOS)
def test_bad_scenarios_name_the_file_and_the_key(tmp_path, text, key):
    p = write(tmp_path, text)
    with pytest.raises(ConfigFileError) as err:
        load_scenario(p)
    assert str(p) in str(err.value) and key in str(err.value)


def test_missing_scenario_file():
    with pytest.raises(ConfigFileError, match="no such file"):
        load_scenario("/no/such/scenario.toml")


def sweep_text(scenario="s.toml", extra=""):
    return f'name = "w"\nscenarios = ["{scenario}"]\n{extra}'


BAD_SWEEPS = [
    (sweep_text(extra="surfaces = []\n"), "surfaces"),
    ('name = "w"\nscenarios = []\n', "scenarios"),
    (sweep_text("missing.toml"), "missing.toml"),
    (sweep_text(extra="controllers = ['magic']\n"), "controller"),
    (sweep_text(extra="seeds = ['one']\n"), "seeds"),
    (sweep_text(extra="speeds_kph = [5.0]\n"), "speeds_kph"),
    (sweep_text(extra="drivers = ['robot']\n"), "driver"),
    (sweep_text(extra="unknown = 1\n"), "unknown"),
    ("scenarios = [", "malformed TOML"),
]


@pytest.mark.parametrize("text, key", BAD_SWEEPS)
def test_bad_sweeps_name_the_file_and_the_key(tmp_path, text, key):
    write(tmp_path, GOOD)
    p = write(tmp_path, text, "w.toml")
    with pytest.raises(ConfigFileError) as err:
        load_sweep(p)
    assert key in str(err.value) and "w.toml" in str(err.value)


def test_surface_placeholder_needs_a_surfaces_axis(tmp_path):
    write(tmp_path, GOOD.replace('surface = "dry"', 'surface = "{surface}"'))
    p = write(tmp_path, sweep_text(), "w.toml")
    with pytest.raises(ConfigFileError, match="surfaces"):
        load_sweep(p)


def test_a_speeds_axis_keeps_a_speed_profile(tmp_path):
    write(tmp_path, GOOD.replace("kph = 50.0", "profile = [[0.0, 40.0], [4.0, 50.0]]"))
    write(tmp_path, GOOD.replace('name = "t"', 'name = "c"'), "c.toml")
    text = 'name = "w"\nscenarios = ["s.toml", "c.toml"]\nspeeds_kph = [30.0, 60.0]\n'
    _, runs = load_sweep(write(tmp_path, text, "w.toml"))
    profiled = [r for r in runs if r.scenario.name == "t"]
    assert len(profiled) == 1 and profiled[0].scenario.speed.profile is not None
    assert sorted(r.scenario.speed.kph for r in runs if r.scenario.name == "c") == [30.0, 60.0]
    # an axis that no scenario of the sweep takes is an error naming them
    alone = write(tmp_path, sweep_text(extra="speeds_kph = [30.0, 60.0]\n"), "alone.toml")
    with pytest.raises(ConfigFileError, match=r"speeds_kph: no scenario .*s\.toml has a speed"):
        load_sweep(alone)


def test_a_surfaces_axis_is_taken_by_the_scenarios_with_the_placeholder(tmp_path):
    write(tmp_path, GOOD)  # its own surface: one run
    placeholder = GOOD.replace('name = "t"', 'name = "u"').replace('"dry"', '"{surface}"')
    write(tmp_path, placeholder, "u.toml")
    text = 'name = "w"\nscenarios = ["s.toml", "u.toml"]\nsurfaces = ["ice", "snow"]\n'
    _, runs = load_sweep(write(tmp_path, text, "w.toml"))
    assert sorted(r.surface for r in runs) == ["dry", "ice", "snow"]
    fixed = write(tmp_path, sweep_text(extra='surfaces = ["ice", "snow"]\n'), "fixed.toml")
    with pytest.raises(ConfigFileError, match=r"surfaces: no scenario .*s\.toml has no"):
        load_sweep(fixed)  # not one silent dry run


def test_a_sweep_wall_time_limit_reaches_every_run_and_leaves_the_ids(tmp_path):
    write(tmp_path, GOOD)
    plain = load_sweep(write(tmp_path, sweep_text(), "a.toml"))[1]
    limited = load_sweep(write(tmp_path, sweep_text(extra="max_wall_s = 30.0\n"), "b.toml"))[1]
    assert plain[0].scenario.max_wall_s == 600.0 and limited[0].scenario.max_wall_s == 30.0
    assert plain[0].run_id == limited[0].run_id  # a clock limit does not change the results


def test_a_file_nested_too_deeply_is_one_error_not_a_recursion_error(tmp_path):
    p = write(tmp_path, "x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ConfigFileError, match="nested too deeply"):
        load_scenario(p)
    with pytest.raises(ConfigFileError, match="nested too deeply"):
        load_sweep(p)


def test_axes_multiply_and_substitute(tmp_path):
    write(tmp_path, GOOD.replace('surface = "dry"', 'surface = "{surface}"'))
    p = write(
        tmp_path,
        sweep_text(extra="surfaces = ['dry', 'ice']\nseeds = [1, 2, 3]\nspeeds_kph = [30.0]\n"),
        "w.toml",
    )
    _, runs = load_sweep(p)
    assert len(runs) == 6
    assert {(r.surface, r.scenario.seed) for r in runs} == {
        (s, k) for s in ("dry", "ice") for k in (1, 2, 3)
    }
    assert all(r.scenario.speed.kph == 30.0 for r in runs)
    assert all(r.scenario.segments[0].surface == r.surface for r in runs)
