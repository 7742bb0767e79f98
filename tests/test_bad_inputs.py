"""The catalogue of bad inputs.

Every one raises a typed project error naming the field or file, before any
simulator call, and leaves nothing in the output folder.  Command-line cases
check the exit status 2 and the message on stderr.
"""

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from sbw_eval.cli import main
from sbw_eval.errors import ConfigFileError, ParameterError, SbwError

ROAD = """
name = "t"
env = "road"
duration_s = 5.0

[speed]
kph = 50.0

[[segments]]
length_m = 1600.0
surface = "dry"
"""

HIGHWAY = """
name = "h"
env = "highway"
duration_s = 5.0

[speed]
kph = 80.0

[[segments]]
road = ["0", "1"]
start_m = 10.0
end_m = 20.0
surface = "wet"
"""

SUMO = """
name = "s"
env = "sumo"
duration_s = 5.0

[speed]
kph = 80.0

[[segments]]
surface = "dry"

[network]
net_file = "net.net.xml"
route_file = "r.rou.xml"
"""


def _scenario(text):
    def call(tmp, out):
        from scenarios.schema import load_scenario

        (tmp / "net.net.xml").write_text("<net/>")
        (tmp / "r.rou.xml").write_text("<routes/>")
        p = tmp / "s.toml"
        p.write_text(text)
        load_scenario(p)

    return call


def _sweep(text, scenario=ROAD):
    def call(tmp, out):
        from sbw_eval.batch.engine import run_batch

        (tmp / "s.toml").write_text(scenario)
        p = tmp / "w.toml"
        p.write_text(text)
        run_batch(p, out)

    return call


def _cli(*argv):
    def call(tmp, out):
        (tmp / "s.toml").write_text(ROAD)
        args = [a.replace("{tmp}", str(tmp)).replace("{out}", str(out)) for a in argv]
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(args)
        assert code == 2 and err.getvalue().startswith("error: ")
        raise ParameterError("cli", err.getvalue())  # carries stderr to the common check

    return call


def _road_env_step(action):
    def call(tmp, out):
        from envs.road_env import SbwRoadEnv

        env = SbwRoadEnv()
        env.reset(seed=0)
        env.step(action)

    return call


def _road_env_reset(options):
    def call(tmp, out):
        from envs.road_env import SbwRoadEnv

        SbwRoadEnv().reset(seed=0, options=options)

    return call


def _highway_env_step(action):
    def call(tmp, out):
        from envs.highway import SbwHighwayEnv

        env = SbwHighwayEnv(vehicles=2)
        env.reset(seed=0)
        env.step(action)

    return call


def _api(factory):
    def call(tmp, out):
        factory()

    return call


def _sumo_env(**kwargs):
    def call(tmp, out):
        from envs.sumo_env import SbwSumoEnv

        (tmp / "bad.net.xml").write_text("<net><edge id='x'/></net>")
        (tmp / "r.rou.xml").write_text("<routes/>")
        kw = {k: str(v).replace("{tmp}", str(tmp)) for k, v in kwargs.items()}
        env = SbwSumoEnv(**kw)
        env.close()

    return call


def _import(name):
    return __import__(name, fromlist=["_"])


# fmt: off
CASES = [
    # --- Python API
    (
        "passivity: resolution 0",
        _api(lambda: _import("sbw_eval.stack.sensors").SensorParams(resolution_rad=0.0)),
        ParameterError,
        "resolution_rad",
    ),
    (
        "sensor: gamma 1",
        _api(lambda: _import("sbw_eval.stack.sensors").SensorParams(iir_gamma=1.0)),
        ParameterError,
        "iir_gamma",
    ),
    (
        "sensor: T nan",
        _api(lambda: _import("sbw_eval.stack.sensors").SensorParams(sample_time_s=float("nan"))),
        ParameterError,
        "sample_time_s",
    ),
    (
        "controller unknown",
        _api(lambda: _import("sbw_eval.stack.simulate").SbwConfig(controller="magic")),
        ParameterError,
        "controller",
    ),
    (
        "road: no segments",
        _api(lambda: _import("envs.road_geometry").RoadSpec(segments=())),
        ParameterError,
        "segments",
    ),
    (
        "road: mu override 0",
        _api(lambda: _import("envs.road_geometry").RoadSpec(segments=((100.0, "dry", 0.0),))),
        ParameterError,
        "mu",
    ),
    (
        "road env: decision_hz 0",
        _api(lambda: _import("envs.road_env").SbwRoadEnv(decision_hz=0)),
        ParameterError,
        "decision_hz",
    ),
    (
        "road env: decision_hz 7",
        _api(lambda: _import("envs.road_env").SbwRoadEnv(decision_hz=7)),
        ParameterError,
        "decision_hz",
    ),
    (
        "road env: duration 0",
        _api(lambda: _import("envs.road_env").SbwRoadEnv(duration_s=0.0)),
        ParameterError,
        "duration_s",
    ),
    (
        "road env: speed profile backwards",
        _api(
            lambda: _import("envs.road_env").SbwRoadEnv(
                speed_profile_kph=((0.0, 50.0), (0.0, 60.0))
            )
        ),
        ParameterError,
        "speed_profile_kph",
    ),
    (
        "friction patch: surface",
        _api(lambda: _import("envs.highway").FrictionPatch(road=("0", "1"), surface="lava")),
        ParameterError,
        "surface",
    ),
    (
        "highway: vehicles -1",
        _api(lambda: _import("envs.highway").SbwHighwayEnv(vehicles=-1)),
        ParameterError,
        "vehicles",
    ),
    (
        "driver: unknown param",
        _api(lambda: _import("drivers.catalogue").make_driver("weave", 0.02, wobble=1)),
        ParameterError,
        "wobble",
    ),
    (
        "driver: policy missing",
        _api(lambda: _import("drivers.catalogue").make_driver("policy:/no/such.zip")),
        ParameterError,
        "no/such",
    ),
    (
        "cruise: time gap 0",
        _api(lambda: _import("envs.longitudinal").CruiseParams(time_gap_s=0.0)),
        ParameterError,
        "time_gap_s",
    ),
    # --- environments
    ("road step: nan", _road_env_step(np.array([np.nan])), ParameterError, "action"),
    ("road step: inf", _road_env_step(np.array([np.inf])), ParameterError, "action"),
    ("road step: shape", _road_env_step(np.zeros(3)), ParameterError, "action"),
    ("road step: text", _road_env_step("left"), ParameterError, "action"),
    ("road reset: speed", _road_env_reset({"speed_kph": -5.0}), ParameterError, "speed_kph"),
    ("road reset: unknown", _road_env_reset({"mu": 0.3}), ParameterError, "options"),
    ("highway step: nan", _highway_env_step(np.array([np.nan])), ParameterError, "action"),
    (
        "sumo: missing network",
        _sumo_env(net_file="{tmp}/none.net.xml", route_file="{tmp}/r.rou.xml"),
        ConfigFileError,
        "none.net.xml",
    ),
    (
        "sumo: malformed network",
        _sumo_env(net_file="{tmp}/bad.net.xml", route_file="{tmp}/r.rou.xml"),
        ConfigFileError,
        "bad.net.xml",
    ),
    # --- scenario files
    ("scenario: malformed TOML", _scenario("name = ["), ConfigFileError, "malformed TOML"),
    ("scenario: unknown key", _scenario(ROAD + "\ncolour = 1\n"), ConfigFileError, "colour"),
    (
        "scenario: wrong type",
        _scenario(ROAD.replace("duration_s = 5.0", "duration_s = 'x'")),
        ConfigFileError,
        "duration_s",
    ),
    (
        "scenario: negative duration",
        _scenario(ROAD.replace("duration_s = 5.0", "duration_s = -5.0")),
        ConfigFileError,
        "duration_s",
    ),
    (
        "scenario: zero duration",
        _scenario(ROAD.replace("duration_s = 5.0", "duration_s = 0.0")),
        ConfigFileError,
        "duration_s",
    ),
    (
        "scenario: zero decision rate",
        _scenario(ROAD + "\ndecision_hz = 0\n"),
        ConfigFileError,
        "decision_hz",
    ),
    (
        "scenario: mu 0",
        _scenario(ROAD.replace('surface = "dry"', 'surface = "dry"\nmu = 0.0')),
        ConfigFileError,
        "mu",
    ),
    (
        "scenario: mu nan",
        _scenario(ROAD.replace('surface = "dry"', 'surface = "dry"\nmu = nan')),
        ConfigFileError,
        "mu",
    ),
    (
        "scenario: unknown surface",
        _scenario(ROAD.replace('"dry"', '"lava"')),
        ConfigFileError,
        "lava",
    ),
    (
        "scenario: duplicate segment",
        _scenario(HIGHWAY + HIGHWAY[HIGHWAY.index("[[segments]]") :]),
        ConfigFileError,
        "duplicate",
    ),
    (
        "scenario: missing network file",
        _scenario(SUMO.replace("net.net.xml", "gone.net.xml")),
        ConfigFileError,
        "gone.net.xml",
    ),
    (
        "scenario: missing file",
        lambda tmp, out: _import("scenarios.schema").load_scenario(tmp / "none.toml"),
        ConfigFileError,
        "none.toml",
    ),
    # --- sweep files (through the batch: nothing may be written)
    ("sweep: malformed TOML", _sweep("name = ["), ConfigFileError, "malformed TOML"),
    ("sweep: empty", _sweep('name = "w"\nscenarios = []\n'), ConfigFileError, "scenarios"),
    (
        "sweep: empty axis",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nseeds = []\n'),
        ConfigFileError,
        "seeds",
    ),
    (
        "sweep: unknown key",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nworkers = 3\n'),
        ConfigFileError,
        "workers",
    ),
    (
        "sweep: missing scenario",
        _sweep('name = "w"\nscenarios = ["none.toml"]\n'),
        ConfigFileError,
        "none.toml",
    ),
    (
        "sweep: bad scenario inside",
        _sweep('name = "w"\nscenarios = ["s.toml"]\n', ROAD + "\nx = 1\n"),
        ConfigFileError,
        "s.toml",
    ),
    (
        "sweep: zero duration",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nduration_s = 0\n'),
        ConfigFileError,
        "duration_s",
    ),
    # --- command line
    (
        "cli: batch workers 0",
        _cli("batch", "{tmp}/s.toml", "--out", "{out}", "--workers", "0"),
        ParameterError,
        "workers",
    ),
    (
        "cli: batch bad engine",
        _cli("batch", "{tmp}/s.toml", "--out", "{out}", "--engine", "spark"),
        ParameterError,
        "engine",
    ),
    ("cli: run missing file", _cli("run", "{tmp}/none.toml"), ParameterError, "none.toml"),
    ("cli: report missing dir", _cli("report", "{out}"), ParameterError, "out"),
    ("cli: drive bad env", _cli("drive", "--env", "sbw/None-v0"), ParameterError, "env"),
    ("cli: drive bad driver", _cli("drive", "--driver", "robot"), ParameterError, "driver"),
    (
        "cli: estimate nan speed",
        _cli("estimate", "--surface", "dry", "--speed-kph", "nan"),
        ParameterError,
        "speed_kph",
    ),
    (
        "cli: passivity gamma 1",
        _cli("passivity", "--B-m", "0.1", "--K-m", "1", "--F-m", "0.1", "--k-f", "1",
             "--gamma", "1.0"),
        ParameterError,
        "gamma",
    ),
]
# fmt: on


@pytest.mark.parametrize("name, call, error, text", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_rejected_with_a_typed_error_and_writes_nothing(
    tmp_path, name, call, error, text
):
    out = tmp_path / "out"
    with pytest.raises(SbwError) as err:
        call(tmp_path, out)
    assert isinstance(err.value, error)
    assert text in str(err.value)
    assert not out.exists() or not any(Path(out).rglob("*"))


def test_the_catalogue_is_large_enough():
    assert len(CASES) >= 30
