"""The catalogue of bad inputs.

Every one raises a typed project error naming the field or file, before any
simulator call, and leaves nothing in the output folder.  Command-line cases
check the exit status 2, the message on stderr and that no traceback is
printed.  Cases about a folder the batch must not own use a folder of their
own and check that it is left as it was.
"""

import contextlib
import fcntl
import io
import json
import os
import shutil
import zipfile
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


def _cli(*argv, setup=None):
    def call(tmp, out):
        (tmp / "s.toml").write_text(ROAD)
        (tmp / "w.toml").write_text('name = "w"\nscenarios = ["s.toml"]\n')
        (tmp / "binary.toml").write_bytes(BINARY)
        (tmp / "afile").write_text("x")
        if setup is not None:
            setup(tmp)
        args = [a.replace("{tmp}", str(tmp)).replace("{out}", str(out)) for a in argv]
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(args)
        assert code == 2 and err.getvalue().startswith("error: ")
        assert "Traceback" not in err.getvalue()
        raise ParameterError("cli", err.getvalue())  # carries stderr to the common check

    return call


BINARY = bytes(range(256)) * 4
"""A file that is not text."""


def _binary_scenario(tmp, out):
    from scenarios.schema import load_scenario

    (tmp / "b.toml").write_bytes(BINARY)
    load_scenario(tmp / "b.toml")


def _binary_sweep(tmp, out):
    from sbw_eval.batch.engine import run_batch

    (tmp / "b.toml").write_bytes(BINARY)
    run_batch(tmp / "b.toml", out)


def _long_run_id(tmp, out):
    from drivers.catalogue import LEARNED_BUNDLE
    from sbw_eval.batch.engine import run_batch

    policy = tmp / ("p" * 200)  # the driver's name goes into the run id
    shutil.copytree(LEARNED_BUNDLE, policy)
    (tmp / "s.toml").write_text(ROAD)
    (tmp / "w.toml").write_text(
        f'name = "w"\nscenarios = ["s.toml"]\ndrivers = ["policy:{policy}"]\n'
    )
    run_batch(tmp / "w.toml", out)


def _batch_into(make_folder, scenario=ROAD):
    """A batch into a folder the batch must not take; the folder is left as it was."""

    def call(tmp, out):
        from sbw_eval.batch.engine import run_batch

        (tmp / "s.toml").write_text(scenario)
        (tmp / "w.toml").write_text('name = "w"\nscenarios = ["s.toml"]\n')
        target = make_folder(tmp)
        before = _files(target)
        try:
            run_batch(tmp / "w.toml", target)
        finally:
            assert _files(target) == before

    return call


def _files(folder):
    folder = Path(folder)
    if not folder.is_dir():
        return None
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _users_folder(tmp):
    mine = tmp / "mine"
    mine.mkdir()
    (mine / "episodes.csv").write_text("my,own\n1,2\n")
    return mine


def _other_batch(tmp):
    mine = tmp / "mine"
    mine.mkdir()
    (mine / "sweep.json").write_text(json.dumps([{"run_id": "another-run-s0-00000000"}]))
    return mine


def _bad_sweep_json(tmp):
    mine = tmp / "mine"
    mine.mkdir()
    (mine / "sweep.json").write_text("[1, 2")
    return mine


def _a_file(tmp):
    (tmp / "afile").write_text("x")
    return tmp / "afile"


def _under_a_file(tmp):
    (tmp / "afile").write_text("x")
    return tmp / "afile" / "out"


def _locked(tmp):
    state = tmp / "locked" / ".sbw-batch"
    state.mkdir(parents=True)
    fd = os.open(state / "lock", os.O_RDWR | os.O_CREAT)
    os.write(fd, b"4242\n")
    fcntl.flock(fd, fcntl.LOCK_EX)  # another open file: the batch's own attempt conflicts
    _HELD.append(fd)
    return tmp / "locked"


_HELD: list[int] = []
"""Lock descriptors held by the catalogue (a batch already running into a folder)."""


def _sumo_friction(value):
    def call(tmp, out):
        from envs.sumo_net import DEFAULT_NET_FILE, DEFAULT_ROUTE_FILE, validate_network

        text = DEFAULT_NET_FILE.read_text()
        assert 'friction="0.50"' in text
        net = tmp / "f.net.xml"
        net.write_text(text.replace('friction="0.50"', f'friction="{value}"', 1))
        validate_network(net, [DEFAULT_ROUTE_FILE])

    return call


def _policy_zip(make):
    def call(tmp, out):
        from drivers.learned import Sb3Driver

        path = tmp / "policy.zip"
        make(path)
        Sb3Driver.load(path)

    return call


def _zip_without_data(path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("policy.pth", b"")


def _half_copied_zip(path):
    _zip_without_data(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _zip_with_damaged_policy(path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps({"policy_class": {":type:": "<class 'type'>"}}))
        z.writestr("policy.pth", b"PK\x03\x04 truncated")


def _report_folder(tmp, extra=None):
    """A minimal batch folder with both tables; ``extra(folder)`` spoils it."""
    import pandas as pd

    folder = tmp / "batch"
    folder.mkdir()
    pd.DataFrame(
        {"run_id": ["r"], "surface": ["dry"], "controller": ["proposed"], "driver": ["weave"],
         "seed": [0], "segment_id": ["0"]}
    ).to_csv(folder / "segments.csv", index=False)  # fmt: skip
    pd.DataFrame({"run_id": ["r"], "status": ["ok"]}).to_csv(folder / "episodes.csv", index=False)
    if extra is not None:
        extra(folder)
    return folder


def _report(extra):
    def call(tmp, out):
        from reports.report import write_report

        folder = _report_folder(tmp, extra)
        before = _files(folder)
        try:
            write_report(folder)
        finally:
            assert _files(folder) == before

    return call


def _figures_file(folder):
    (folder / "figures").write_text("mine")


def _tables_file(folder):
    (folder / "tables").write_text("mine")


def _wrong_manifest(folder):
    state = folder / ".sbw-batch"
    state.mkdir()
    (state / "tables.json").write_text(
        json.dumps({"episodes.csv": {"sha256": "0" * 64, "bytes": 1, "rows": 1}})
    )


def _rows_not_recorded(folder):
    (folder / "sweep.json").write_text(json.dumps([{"run_id": "r"}, {"run_id": "q"}]))
    (folder / "runs").mkdir()
    for run_id in ("r", "q"):
        (folder / "runs" / f"{run_id}.json").write_text(
            json.dumps({"episode": {"run_id": run_id, "status": "ok", "n_segments": 1}})
        )


def _road_env_step(action):
    def call(tmp, out):
        from envs.road_env import SbwRoadEnv

        env = SbwRoadEnv()
        env.reset(seed=0)
        env.step(action)

    return call


def _road_env_step_value(make):
    return _road_env_step(make())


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
    # --- scenario files: strict types (a boolean or text is not a number)
    (
        "scenario: duration true",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = true')),
        ConfigFileError,
        'duration_s',
    ),
    (
        "scenario: seed true",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\nseed = true')),
        ConfigFileError,
        'seed',
    ),
    (
        "scenario: decision rate true",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\ndecision_hz = true')),
        ConfigFileError,
        'decision_hz',
    ),
    (
        "scenario: mu true",
        _scenario(ROAD.replace('surface = "dry"', 'surface = "dry"\nmu = true')),
        ConfigFileError,
        'mu',
    ),
    (
        "scenario: length true",
        _scenario(ROAD.replace('length_m = 1600.0', 'length_m = true')),
        ConfigFileError,
        'length_m',
    ),
    (
        "scenario: speed true",
        _scenario(ROAD.replace('kph = 50.0', 'kph = true')),
        ConfigFileError,
        'kph',
    ),
    (
        "scenario: speed profile with a boolean",
        _scenario(ROAD.replace('kph = 50.0', 'profile = [[0.0, true]]')),
        ConfigFileError,
        'profile',
    ),
    (
        "scenario: duration as text",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = "5"')),
        ConfigFileError,
        'duration_s',
    ),
    (
        "scenario: duration 1e-9",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 1e-9')),
        ConfigFileError,
        'duration_s',
    ),
    (
        "scenario: duration inf",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = inf')),
        ConfigFileError,
        'duration_s',
    ),
    (
        "scenario: duration over an hour",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 7200.0')),
        ConfigFileError,
        'duration_s',
    ),
    (
        "scenario: seed -1",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\nseed = -1')),
        ConfigFileError,
        'seed',
    ),
    (
        "scenario: seed 2^32",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\nseed = 4294967296')),
        ConfigFileError,
        'seed',
    ),
    (
        "scenario: seed 1.5",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\nseed = 1.5')),
        ConfigFileError,
        'seed',
    ),
    (
        "scenario: fault seed true",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\nfaults = { seed = true }')),
        ConfigFileError,
        'faults',
    ),
    (
        "scenario: fault bias true",
        _scenario(ROAD.replace(
            'duration_s = 5.0',
            'duration_s = 5.0\n[faults.hand_wheel_sensor]\nbias_deg = true\n',
        )),
        ConfigFileError,
        'bias_deg',
    ),
    (
        "scenario: unknown fault preset",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\nfaults = "gremlins"')),
        ConfigFileError,
        'gremlins',
    ),
    (
        "scenario: speed 5 km/h",
        _scenario(ROAD.replace('kph = 50.0', 'kph = 5.0')),
        ConfigFileError,
        'kph',
    ),
    (
        "scenario: decision rate 7",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\ndecision_hz = 7')),
        ConfigFileError,
        'decision_hz',
    ),
    (
        "scenario: unknown controller",
        _scenario(ROAD.replace('duration_s = 5.0', 'duration_s = 5.0\ncontroller = "magic"')),
        ConfigFileError,
        'magic',
    ),
    (
        "scenario: unknown env",
        _scenario(ROAD.replace('env = "road"', 'env = "moon"')),
        ConfigFileError,
        'env',
    ),
    (
        "scenario: empty name",
        _scenario(ROAD.replace('name = "t"', 'name = ""')),
        ConfigFileError,
        'name',
    ),
    (
        "scenario: driver param true",
        _scenario(ROAD.replace(
            'duration_s = 5.0',
            'duration_s = 5.0\n[driver]\nname = "weave"\nparams = { amplitude_rad = true }',
        )),
        ConfigFileError,
        'amplitude_rad',
    ),
    (
        "scenario: lane true",
        _scenario(HIGHWAY.replace("end_m = 20.0", "end_m = 20.0\nlane = true")),
        ConfigFileError,
        "lane",
    ),
    (
        "scenario: vehicles true",
        _scenario(HIGHWAY + "\n[traffic]\nvehicles = true\n"),
        ConfigFileError,
        "vehicles",
    ),
    (
        "scenario: sections on highway",
        _scenario(HIGHWAY + "\n[[sections]]\nlength_m = 100.0\ncurvature_1pm = 0.0\n"),
        ConfigFileError,
        "sections",
    ),
    ("scenario: binary file", _binary_scenario, ConfigFileError, "UTF-8"),
    # --- sweep files: strict types, names, binary
    (
        "sweep: seeds booleans",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nseeds = [true, false]\n'),
        ConfigFileError,
        "seeds",
    ),
    (
        "sweep: seed -1",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nseeds = [-1]\n'),
        ConfigFileError,
        "seeds",
    ),
    (
        "sweep: speed true",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nspeeds_kph = [true]\n'),
        ConfigFileError,
        "speeds_kph",
    ),
    (
        "sweep: duration true",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nduration_s = true\n'),
        ConfigFileError,
        "duration_s",
    ),
    (
        "sweep: duration 1e-9",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nduration_s = 1e-9\n'),
        ConfigFileError,
        "duration_s",
    ),
    (
        "sweep: unknown surface",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nsurfaces = ["lava"]\n',
               ROAD.replace('"dry"', '"{surface}"')),
        ConfigFileError,
        "lava",
    ),
    (
        "sweep: placeholder without surfaces",
        _sweep('name = "w"\nscenarios = ["s.toml"]\n', ROAD.replace('"dry"', '"{surface}"')),
        ConfigFileError,
        "surfaces",
    ),
    (
        "sweep: unknown controller",
        _sweep('name = "w"\nscenarios = ["s.toml"]\ncontrollers = ["magic"]\n'),
        ConfigFileError,
        "magic",
    ),
    (
        "sweep: unknown driver",
        _sweep('name = "w"\nscenarios = ["s.toml"]\ndrivers = ["robot"]\n'),
        ConfigFileError,
        "robot",
    ),
    (
        "sweep: unknown fault preset",
        _sweep('name = "w"\nscenarios = ["s.toml"]\nfaults = ["gremlins"]\n'),
        ConfigFileError,
        "gremlins",
    ),
    (
        "sweep: scenarios not a list",
        _sweep('name = "w"\nscenarios = "s.toml"\n'),
        ConfigFileError,
        "scenarios",
    ),
    (
        "sweep: same scenario twice",
        _sweep('name = "w"\nscenarios = ["s.toml", "s.toml"]\n'),
        ConfigFileError,
        "duplicate",
    ),
    (
        "sweep: name true",
        _sweep('name = true\nscenarios = ["s.toml"]\n'),
        ConfigFileError,
        "name",
    ),
    (
        "sweep: scenario named like a temporary file",
        _sweep('name = "w"\nscenarios = ["s.toml"]\n', ROAD.replace('"t"', '".a.tmp-b"')),
        ConfigFileError,
        ".a.tmp-b",
    ),
    (
        "sweep: scenario name with a slash",
        _sweep('name = "w"\nscenarios = ["s.toml"]\n', ROAD.replace('"t"', '"a/b"')),
        ConfigFileError,
        "a/b",
    ),
    ("sweep: run id over 200 bytes", _long_run_id, ConfigFileError, "run id"),
    ("sweep: binary file", _binary_sweep, ConfigFileError, "UTF-8"),
    # --- the batch folder: never one the batch does not own
    ("batch: a user's folder", _batch_into(_users_folder), ConfigFileError, "not a batch folder"),
    ("batch: another sweep's folder", _batch_into(_other_batch), ConfigFileError,
     "different sweep"),
    ("batch: unreadable sweep.json", _batch_into(_bad_sweep_json), ConfigFileError, "sweep.json"),
    ("batch: out is a file", _batch_into(_a_file), ConfigFileError, "is a file"),
    ("batch: out under a file", _batch_into(_under_a_file), ConfigFileError, "under the file"),
    (
        "batch: out in /proc",
        _batch_into(lambda tmp: Path("/proc/sbw-eval-batch")),
        ConfigFileError,
        "/proc/sbw-eval-batch",
    ),
    ("batch: a batch already running", _batch_into(_locked), ConfigFileError, "PID 4242"),
    # --- environments: actions are real numbers of shape (1,)
    ("road step: True", _road_env_step(True), ParameterError, "action"),
    ("road step: [True]", _road_env_step(np.array([True])), ParameterError, "action"),
    ("road step: complex", _road_env_step(np.array([1j])), ParameterError, "action"),
    ("road step: text array", _road_env_step(np.array(["0.5"])), ParameterError, "action"),
    ("road step: object array", _road_env_step(np.array([0.5], dtype=object)), ParameterError,
     "action"),
    ("road step: None", _road_env_step(None), ParameterError, "action"),
    ("road step: (1, 1)", _road_env_step(np.zeros((1, 1))), ParameterError, "action"),
    ("road step: empty", _road_env_step(np.zeros(0)), ParameterError, "action"),
    ("road reset: options text", _road_env_reset("abc"), ParameterError, "options"),
    ("road reset: options list", _road_env_reset([1, 2]), ParameterError, "options"),
    ("road reset: angle 2 rad", _road_env_reset({"theta_init_rad": 2.0}), ParameterError,
     "theta_init_rad"),
    ("road reset: speed true", _road_env_reset({"speed_kph": True}), ParameterError, "speed_kph"),
    ("highway step: True", _highway_env_step(True), ParameterError, "action"),
    ("highway step: complex", _highway_env_step(np.array([1j])), ParameterError, "action"),
    # --- SUMO networks: lane friction checked at load
    ("sumo: friction nan", _sumo_friction("nan"), ConfigFileError, "friction"),
    ("sumo: friction -1", _sumo_friction("-1"), ConfigFileError, "friction"),
    ("sumo: friction 0", _sumo_friction("0"), ConfigFileError, "friction"),
    ("sumo: friction 100", _sumo_friction("100"), ConfigFileError, "friction"),
    ("sumo: friction inf", _sumo_friction("inf"), ConfigFileError, "friction"),
    # --- learned drivers: damaged policy files
    ("policy: zip without data", _policy_zip(_zip_without_data), ParameterError, "policy.zip"),
    ("policy: half-copied zip", _policy_zip(_half_copied_zip), ParameterError, "policy.zip"),
    ("policy: damaged policy", _policy_zip(_zip_with_damaged_policy), ParameterError, "policy.zip"),
    # --- the report: damaged tables and outputs it cannot write
    ("report: figures is a file", _report(_figures_file), ConfigFileError, "figures"),
    ("report: tables is a file", _report(_tables_file), ConfigFileError, "tables"),
    ("report: table not what the batch wrote", _report(_wrong_manifest), ConfigFileError,
     "episodes.csv"),
    ("report: rows against run records", _report(_rows_not_recorded), ConfigFileError,
     "episodes.csv"),
    # --- command line: output paths checked before any work, arguments, files
    ("cli: thesis-cases figure in /proc", _cli("thesis-cases", "--figure", "/proc/x.png"),
     ParameterError, "--figure"),
    ("cli: thesis-cases figure under a file",
     _cli("thesis-cases", "--figure", "{tmp}/afile/x.png"), ParameterError, "--figure"),
    ("cli: return-test figure in /proc", _cli("return-test", "--figure", "/proc/x.png"),
     ParameterError, "--figure"),
    ("cli: fit table in /proc", _cli("fit", "--table-out", "/proc/t.json"), ParameterError,
     "--table-out"),
    ("cli: fit table under a file", _cli("fit", "--table-out", "{tmp}/afile/t.json"),
     ParameterError, "--table-out"),
    ("cli: fit figure a folder", _cli("fit", "--table-out", "{out}.json", "--figure", "{tmp}"),
     ParameterError, "--figure"),
    ("cli: fit targets binary", _cli("fit", "--targets", "{tmp}/binary.toml", "--table-out",
     "{out}.json", "--figure", "{out}.png"), ParameterError, "binary.toml"),
    ("cli: fit targets nan", _cli("fit", "--targets", "{tmp}/nan.toml", "--table-out",
     "{out}.json", "--figure", "{out}.png", setup=lambda tmp: _nan_targets(tmp)),
     ParameterError, "must be finite"),
    ("cli: fit targets missing", _cli("fit", "--targets", "{tmp}/none.toml", "--table-out",
     "{out}.json", "--figure", "{out}.png"), ParameterError, "none.toml"),
    ("cli: passivity resolution 1e308",
     _cli("passivity", "--B-m", "0.1", "--K-m", "1", "--F-m", "0.1", "--k-f", "1", "--gamma",
          "0.5", "--resolution-deg", "1e308", "--json"), ParameterError, "passivity"),
    ("cli: passivity resolution nan",
     _cli("passivity", "--B-m", "0.1", "--K-m", "1", "--F-m", "0.1", "--k-f", "1", "--gamma",
          "0.5", "--resolution-deg", "nan"), ParameterError, "resolution"),
    ("cli: drive seed -1", _cli("drive", "--seed", "-1"), ParameterError, "--seed"),
    ("cli: drive seed 2^32", _cli("drive", "--seed", "4294967296"), ParameterError, "--seed"),
    ("cli: run binary scenario", _cli("run", "{tmp}/binary.toml"), ParameterError, "binary.toml"),
    ("cli: batch binary sweep", _cli("batch", "{tmp}/binary.toml", "--out", "{out}"),
     ParameterError, "binary.toml"),
    ("cli: batch out in /proc", _cli("batch", "{tmp}/w.toml", "--out", "/proc/sbw-out"),
     ParameterError, "/proc/sbw-out"),
    ("cli: batch out under a file", _cli("batch", "{tmp}/w.toml", "--out", "{tmp}/afile/o"),
     ParameterError, "afile"),
    ("cli: batch out is a file", _cli("batch", "{tmp}/w.toml", "--out", "{tmp}/afile"),
     ParameterError, "afile"),
    ("cli: batch max attempts 0",
     _cli("batch", "{tmp}/w.toml", "--out", "{out}", "--max-attempts", "0"), ParameterError,
     "max_attempts"),
    ("cli: batch workers 65", _cli("batch", "{tmp}/w.toml", "--out", "{out}", "--workers", "65"),
     ParameterError, "workers"),
    ("cli: demo missing sweep", _cli("demo", "--out", "{out}", "--sweep", "/no/such.toml"),
     ParameterError, "/no/such.toml"),
    ("cli: demo workers 0", _cli("demo", "--out", "{out}", "--workers", "0"), ParameterError,
     "--workers"),
    ("cli: report of a file", _cli("report", "{tmp}/afile"), ParameterError, "afile"),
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
    while _HELD:
        os.close(_HELD.pop())
    assert isinstance(err.value, error)
    assert text in str(err.value)
    assert not out.exists() or not any(Path(out).rglob("*"))
    assert not Path(f"{out}.json").exists() and not Path(f"{out}.png").exists()


def _nan_targets(tmp):
    from sbw_eval.stack.fitting import DEFAULT_TARGETS_PATH

    text = Path(DEFAULT_TARGETS_PATH).read_text()
    start = text.index("torque_nm = [") + len("torque_nm = [")
    end = text.index(",", start)
    (tmp / "nan.toml").write_text(text[:start] + "nan" + text[end:])


def test_the_catalogue_is_large_enough():
    assert len(CASES) >= 120
