"""Bad plug-in controllers, sweep axes, deep files and wall-time limits.

The companion of :mod:`tests.test_bad_inputs` for what users bring as code
(``package.module:Name``) and the limits a run lives under.  A command-line
case checks exit status 2, exactly one line on stderr (``error: …`` naming
the plug-in or file and the cause), no traceback, and that nothing the
command should not run was run (a marker file a refused plug-in would write).
Batch cases check that a failing plug-in is a failed run with its reason,
and that the other runs are done.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import os
import textwrap
from pathlib import Path

import pytest

from sbw_eval.cli import main

_COUNTER = itertools.count()

HEAD = (
    "import math, sys\nimport numpy as np\nfrom sbw_eval.stack.controllers import FeelController\n"
)

ZERO_STEP = """
def step(sig, a, b, rho, p, x):
    return 0.0, 0.0, 0.0
"""


def _scenario(controller: str, duration_s: float = 0.2, extra: str = "") -> str:
    return (
        f'name = "p"\nenv = "road"\nduration_s = {duration_s}\ncontroller = "{controller}"\n'
        f'{extra}\n[speed]\nkph = 50.0\n\n[[segments]]\nlength_m = 1600.0\nsurface = "dry"\n'
    )


def _module(tmp: Path, source: str, monkeypatch: pytest.MonkeyPatch) -> str:
    """Write a plug-in module with a name of its own; returns the module's name."""
    name = f"bad_plugin_{next(_COUNTER)}_{tmp.name.replace('-', '_')}"[:60]
    (tmp / f"{name}.py").write_text(textwrap.dedent(source))
    monkeypatch.syspath_prepend(str(tmp))
    return name


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _assert_one_line_error(code: int, err: str, *texts: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and "Traceback" not in err
    for text in texts:
        assert text in lines[0], lines[0]


# ------------------------------------------------------------------ loading a plug-in
MARKER = "touched.txt"
"""What a plug-in that must never be called would write (in the test's folder)."""

# (id, module source (HEAD prepended) or None for a given path, attribute or path, texts)
LOAD_CASES = [
    ("no such module", None, "nosuch_pkg_h3.mod:X", ["no module named 'nosuch_pkg_h3'"]),
    ("syntax error", "def broken(:\n    pass\n", "X", ["syntax error in", "line 4"]),
    ("raises at import", "raise RuntimeError('boom at import')\n", "X",
     ["raised at import", "RuntimeError: boom at import"]),
    ("exits at import", "sys.exit(3)\n", "X", ["raised at import", "SystemExit"]),
    ("imports a missing package", "import nosuch_dependency_h3\n", "X",
     ["failed", "ModuleNotFoundError", "nosuch_dependency_h3"]),
    ("no such attribute", ZERO_STEP, "MISSING", ["has no attribute 'MISSING'"]),
    ("os:abort", None, "os:abort", ["'os:abort'", "builtin_function_or_method", "allowed"]),
    ("sys:exit", None, "sys:exit", ["'sys:exit'", "builtin_function_or_method", "allowed"]),
    ("builtins:print", None, "builtins:print", ["builtin_function_or_method", "allowed"]),
    ("a class", None, "sbw_eval.stack.controllers:FeelController", ["is a type", "allowed"]),
    ("a number", "X = 3.0\n", "X", ["is a float, not a FeelController"]),
    ("a function of another module",
        "from json import dumps as X\n",
        "X",
        ["function of 'json'"]),
    ("factory without annotation",
     ZERO_STEP + f"def make():\n    open({MARKER!r}, 'w').write('x')\n", "make",
     ["not annotated '-> FeelController'"]),
    ("factory with an argument",
     ZERO_STEP + f"def make(k) -> FeelController:\n    open({MARKER!r}, 'w').write('x')\n",
     "make", ["takes arguments ['k']"]),
    ("lambda factory", "X = lambda: None\n", "X", ["not annotated"]),
    ("factory raises",
     ZERO_STEP + "def make() -> FeelController:\n    raise ValueError('no gains')\n", "make",
     ["the factory raised ValueError: no gains"]),
    ("factory returns text", ZERO_STEP + "def make() -> FeelController:\n    return 'x'\n",
     "make", ["the factory returned a str"]),
    ("uses_update text", ZERO_STEP + "X = FeelController(name='x', step=step, uses_update='yes')\n",
     "X", ["uses_update: must be true or false", "'yes'"]),
    ("state_size boolean", ZERO_STEP + "X = FeelController(name='x', step=step, state_size=True)\n",
     "X", ["state_size: must be an integer"]),
    ("state_size too large", ZERO_STEP + "X = FeelController(name='x', step=step, state_size=99)\n",
     "X", ["state_size: must be in [0, 8]"]),
    ("initial state NaN",
     ZERO_STEP
     + "X = FeelController(name='x', step=step, state_size=1, initial_state=[math.nan])\n",
     "X", ["initial_state: must be finite"]),
    ("step not callable", "X = FeelController(name='x', step=3)\n", "X",
     ["step: must be callable"]),
    ("factory exits", ZERO_STEP + "def make() -> FeelController:\n    sys.exit(0)\n", "make",
     ["the factory raised SystemExit"]),
]  # fmt: skip


def _controller_path(tmp, monkeypatch, source, attr):
    if source is None:
        return attr
    return f"{_module(tmp, HEAD + source, monkeypatch)}:{attr}"


@pytest.mark.parametrize("case, source, attr, texts", LOAD_CASES, ids=[c[0] for c in LOAD_CASES])
def test_a_plug_in_that_cannot_be_loaded_is_one_line_and_exit_2(
    tmp_path, monkeypatch, case, source, attr, texts
):
    monkeypatch.chdir(tmp_path)
    path = _controller_path(tmp_path, monkeypatch, source, attr)
    (tmp_path / "s.toml").write_text(_scenario(path))
    code, out, err = _cli(["run", str(tmp_path / "s.toml"), "--json"])
    _assert_one_line_error(code, err, "controller", *texts)
    assert out == ""
    assert not (tmp_path / MARKER).exists()  # nothing was called that should not be


@pytest.mark.parametrize(
    "argv, text",
    [
        (["return-test", "--speed-kph", "80", "--controller", "os:abort"], "os:abort"),
        (["flip-test", "--controller", "sys:exit"], "sys:exit"),
        (["compare-feel", "--controllers", "proposed,os:abort"], "os:abort"),
        (["estimate", "--surface", "dry", "--speed-kph", "50", "--controller", "builtins:print"],
         "builtins:print"),
        (["drive", "--driver", "hands-off", "--duration-s", "1", "--controller", "os:abort"],
         "os:abort"),
    ],
    ids=["return-test", "flip-test", "compare-feel", "estimate", "drive"],
)  # fmt: skip
def test_every_command_naming_a_controller_refuses_a_callable_that_is_not_one(argv, text):
    code, _, err = _cli(argv)
    _assert_one_line_error(code, err, "controller", text)


def test_a_module_that_fails_at_import_is_named_by_the_other_commands_too(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    mod = _module(tmp_path, HEAD + "raise KeyError('gain table')\n", monkeypatch)
    for argv in (
        ["return-test", "--speed-kph", "80", "--controller", f"{mod}:X"],
        ["flip-test", "--controller", f"{mod}:X"],
        ["compare-feel", "--controllers", f"{mod}:X"],
        ["estimate", "--surface", "dry", "--speed-kph", "50", "--controller", f"{mod}:X"],
        ["drive", "--driver", "hands-off", "--duration-s", "1", "--controller", f"{mod}:X"],
    ):
        code, _, err = _cli(argv)
        _assert_one_line_error(code, err, "raised at import", "KeyError")


@pytest.mark.slow
def test_a_step_that_raises_fails_the_other_commands_in_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    source = "def step(sig, a, b, rho, p, x):\n    raise KeyError('gain')\n"
    mod = _module(
        tmp_path, HEAD + source + "X = FeelController(name='x', step=step)\n", monkeypatch
    )
    for argv in (
        ["return-test", "--speed-kph", "80", "--controller", f"{mod}:X", "--json"],
        ["flip-test", "--controller", f"{mod}:X"],
        ["compare-feel", "--controllers", f"proposed,{mod}:X"],
    ):
        code, out, err = _cli(argv)
        _assert_one_line_error(code, err, f"'{mod}:X'", "the step raised KeyError: 'gain'")
        assert out == ""


# ------------------------------------------------------------------ running a plug-in
RUN_CASES = [
    ("parameters raises",
     ZERO_STEP + "def params(p, c):\n    raise RuntimeError('no table')\n"
     "X = FeelController(name='x', step=step, parameters=params)\n",
     ["parameters() raised RuntimeError: no table"]),
    ("parameters returns text",
     ZERO_STEP + "X = FeelController(name='x', step=step, parameters=lambda p, c: 'abc')\n",
     ["parameters() must return numbers"]),
    ("step raises",
     "def step(sig, a, b, rho, p, x):\n    return 1.0 / 0.0, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["the step raised ZeroDivisionError"]),
    ("step returns a 2-tuple",
     "def step(sig, a, b, rho, p, x):\n    return 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["got a 2-tuple"]),
    ("step returns text",
     "def step(sig, a, b, rho, p, x):\n    return 'abc'\nX = FeelController(name='x', step=step)\n",
     ["got str"]),
    ("step returns a boolean",
     "def step(sig, a, b, rho, p, x):\n    return True, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["got a bool among them"]),
    ("step returns NaN",
     "def step(sig, a, b, rho, p, x):\n    return math.nan, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["non-finite"]),
    ("step writes past its state",
     "def step(sig, a, b, rho, p, x):\n    x[5] = 1.0\n    return 0.0, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step, state_size=1)\n",
     ["IndexError", "state_size = 1"]),
    ("step exits",
     "def step(sig, a, b, rho, p, x):\n    sys.exit(0)\nX = FeelController(name='x', step=step)\n",
     ["the step raised SystemExit"]),
    ("compiled step returns a 2-tuple",
     "import numba\n@numba.njit\ndef step(sig, a, b, rho, p, x):\n    return 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["three floats", "UniTuple(float64 x 2)"]),
    ("compiled step returns text",
     "import numba\n@numba.njit\ndef step(sig, a, b, rho, p, x):\n    return 'abc'\n"
     "X = FeelController(name='x', step=step)\n",
     ["three floats", "returns Literal[str]"]),
    ("compiled step does not compile",
     "import numba\n@numba.njit\ndef step(sig, a, b, rho, p, x):\n    return sig.nosuch, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["does not compile for six float64 arrays"]),
]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("case, source, texts", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_a_plug_in_that_fails_while_it_runs_is_one_line_and_exit_2(
    tmp_path, monkeypatch, case, source, texts
):
    monkeypatch.chdir(tmp_path)
    path = f"{_module(tmp_path, HEAD + source, monkeypatch)}:X"
    (tmp_path / "s.toml").write_text(_scenario(path))
    code, out, err = _cli(["run", str(tmp_path / "s.toml"), "--json"])
    _assert_one_line_error(code, err, f"'{path}'", *texts)
    assert out == ""


COMPILED_RUN_CASES = [
    ("compiled step raises",
     "@numba.njit\ndef step(sig, a, b, rho, p, x):\n    if sig[8] > 0.0:\n"
     "        raise ValueError('gain out of range')\n    return 0.0, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["the step raised ValueError: gain out of range"]),
    ("compiled step writes far past its state",
     "@numba.njit\ndef step(sig, a, b, rho, p, x):\n    x[100000] = 1.0\n    return 0.0, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step, state_size=1)\n",
     ["IndexError", "state_size = 1"]),
    ("compiled step writes just past its state",
     "@numba.njit\ndef step(sig, a, b, rho, p, x):\n    x[5] = 1.0\n    return 0.0, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step, state_size=1)\n",
     ["IndexError", "state_size = 1"]),
    ("compiled step returns inf",
     "@numba.njit\ndef step(sig, a, b, rho, p, x):\n    return np.inf, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step)\n",
     ["non-finite"]),
    ("compiled helper writes past the state",
     "@numba.njit\ndef helper(x):\n    x[3] = 2.0\n"
     "@numba.njit\ndef step(sig, a, b, rho, p, x):\n    helper(x)\n    return 0.0, 0.0, 0.0\n"
     "X = FeelController(name='x', step=step, state_size=1)\n",
     ["wrote outside its state", "state_size = 1"]),
]  # fmt: skip
"""Compiled steps: each compiles a kernel copy (seconds)."""


@pytest.mark.slow
@pytest.mark.parametrize(
    "case, source, texts", COMPILED_RUN_CASES, ids=[c[0] for c in COMPILED_RUN_CASES]
)
def test_a_compiled_plug_in_that_fails_while_it_runs_is_one_line_and_exit_2(
    tmp_path, monkeypatch, case, source, texts
):
    monkeypatch.chdir(tmp_path)
    path = f"{_module(tmp_path, HEAD + 'import numba' + chr(10) + source, monkeypatch)}:X"
    (tmp_path / "s.toml").write_text(_scenario(path))
    code, out, err = _cli(["run", str(tmp_path / "s.toml"), "--json"])
    _assert_one_line_error(code, err, f"'{path}'", *texts)
    assert out == ""


# ------------------------------------------------------------------ standard output
PRINTING = """
print("loading my controller")
def step(sig, a, b, rho, p, x):
    print("step", sig[0])
    return 0.0, 0.0, 0.0
X = FeelController(name='x', step=step)
"""


@pytest.mark.slow
def test_a_printing_plug_in_leaves_run_json_valid(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    path = f"{_module(tmp_path, HEAD + PRINTING, monkeypatch)}:X"
    (tmp_path / "s.toml").write_text(_scenario(path, duration_s=0.1))
    assert main(["run", str(tmp_path / "s.toml"), "--json"]) == 0
    out, err = capfd.readouterr()
    data = json.loads(out)  # the whole of stdout is the JSON object
    assert data["episode"]["controller"] == path
    assert "loading my controller" in err and "step" in err


# ------------------------------------------------------------------ the wall-time limit
SLOW = """
import time
def step(sig, a, b, rho, p, x):
    time.sleep(0.05)
    return 0.0, 0.0, 0.0
X = FeelController(name='x', step=step)
"""


@pytest.mark.slow
def test_a_slow_plug_in_stops_at_the_wall_time_limit(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = f"{_module(tmp_path, HEAD + SLOW, monkeypatch)}:X"
    (tmp_path / "s.toml").write_text(_scenario(path, duration_s=60.0, extra="max_wall_s = 0.5"))
    code, _, err = _cli(["run", str(tmp_path / "s.toml"), "--json"])
    _assert_one_line_error(code, err, "max_wall_s", "longer than 0.5 s")


@pytest.mark.parametrize(
    "value", ["0.0", "-1.0", "inf", "nan", "1e9", '"abc"', "true"], ids=lambda v: f"max_wall_s={v}"
)
def test_a_bad_wall_time_limit_is_refused(tmp_path, value):
    (tmp_path / "s.toml").write_text(_scenario("proposed", extra=f"max_wall_s = {value}"))
    code, _, err = _cli(["run", str(tmp_path / "s.toml")])
    _assert_one_line_error(code, err, "s.toml", "max_wall_s")


def test_a_bad_wall_time_limit_in_a_sweep_is_refused(tmp_path):
    (tmp_path / "s.toml").write_text(_scenario("proposed"))
    (tmp_path / "w.toml").write_text('name = "w"\nscenarios = ["s.toml"]\nmax_wall_s = 0.0\n')
    code, _, err = _cli(["batch", str(tmp_path / "w.toml"), "--out", str(tmp_path / "o")])
    _assert_one_line_error(code, err, "w.toml", "max_wall_s")
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ sweep axes, deep files
PROFILE = _scenario("proposed").replace("kph = 50.0", "profile = [[0.0, 40.0], [1.0, 50.0]]")


@pytest.mark.parametrize(
    "axis, scenario, texts",
    [
        ('surfaces = ["ice", "snow"]', _scenario("proposed"),
         ["surfaces: no scenario of the sweep takes this axis", "s.toml", "'{surface}'"]),
        ("speeds_kph = [30.0, 60.0]", PROFILE,
         ["speeds_kph: no scenario of the sweep takes this axis", "s.toml", "speed profile"]),
    ],
    ids=["surfaces without placeholder", "speeds over a profile"],
)  # fmt: skip
def test_a_sweep_axis_no_scenario_takes_is_refused(tmp_path, axis, scenario, texts):
    (tmp_path / "s.toml").write_text(scenario)
    (tmp_path / "w.toml").write_text(f'name = "w"\nscenarios = ["s.toml"]\n{axis}\n')
    code, _, err = _cli(["batch", str(tmp_path / "w.toml"), "--out", str(tmp_path / "o")])
    _assert_one_line_error(code, err, "w.toml", *texts)
    assert not (tmp_path / "o").exists()


DEPTH = 100_000


@pytest.mark.parametrize(
    "kind, text",
    [
        ("array", "x = " + "[" * DEPTH + "]" * DEPTH + "\n"),
        ("inline table", "x = " + "{a = " * DEPTH + "1" + "}" * DEPTH + "\n"),
    ],
    ids=["array", "inline table"],
)
@pytest.mark.parametrize("command", ["run", "batch"])
def test_a_file_nested_100000_deep_is_one_line(tmp_path, kind, text, command):
    (tmp_path / "deep.toml").write_text(text)
    argv = [command, str(tmp_path / "deep.toml")]
    if command == "batch":
        argv += ["--out", str(tmp_path / "o")]
    code, _, err = _cli(argv)
    _assert_one_line_error(code, err, "deep.toml", "nested too deeply")
    assert not (tmp_path / "o").exists()


def test_a_target_file_nested_100000_deep_is_one_line(tmp_path):
    (tmp_path / "deep.toml").write_text("x = " + "[" * DEPTH + "]" * DEPTH + "\n")
    out = tmp_path / "t.json"
    code, _, err = _cli(["fit", "--targets", str(tmp_path / "deep.toml"), "--table-out", str(out)])
    _assert_one_line_error(code, err, "deep.toml", "nested too deeply")
    assert not out.exists()


# ------------------------------------------------------------------ in a batch
RAISING = """
def step(sig, a, b, rho, p, x):
    raise RuntimeError('controller lost its table')
X = FeelController(name='x', step=step)
"""
HANGING = """
import time
def step(sig, a, b, rho, p, x):
    print('hanging now')
    while True:
        time.sleep(1.0)
X = FeelController(name='x', step=step)
"""


@pytest.mark.slow
def test_a_batch_with_a_raising_and_a_hanging_plug_in_finishes_the_others(tmp_path):
    import subprocess
    import sys

    import pandas as pd

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "raising_h3.py").write_text(HEAD + RAISING)
    (tmp_path / "hanging_h3.py").write_text(HEAD + HANGING)
    (tmp_path / "s.toml").write_text(_scenario("proposed", duration_s=0.5))
    (tmp_path / "w.toml").write_text(
        'name = "w"\nscenarios = ["s.toml"]\nmax_wall_s = 2.0\n'
        'controllers = ["proposed", "raising_h3:X", "hanging_h3:X", "rack-force"]\n'
    )
    out = tmp_path / "o"
    done = subprocess.run(
        [sys.executable, "-m", "sbw_eval.cli", "batch", "w.toml", "--out", str(out), "--json"],
        cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True,
        text=True, timeout=600,
    )  # fmt: skip
    summary = json.loads(done.stdout)  # the hanging plug-in's print did not reach it
    # the batch finished with failed runs: exit status 1 (0 only when every run is ok)
    assert done.returncode == 1 and summary["failed"] == 2, (summary, done.stderr[-2000:])
    assert "Traceback" not in done.stderr
    episodes = pd.read_csv(out / "episodes.csv").set_index("controller")
    assert (episodes.loc[["proposed", "rack-force"], "status"] == "ok").all()
    bad = episodes.loc["raising_h3:X"]
    assert bad["status"] == "failed" and bad["end_reason"] == "error"
    assert "the step raised RuntimeError: controller lost its table" in bad["error"]
    hung = episodes.loc["hanging_h3:X"]
    assert hung["status"] == "failed" and hung["end_reason"] == "timeout"
    assert "max_wall_s" in hung["error"] and "worker was stopped" in hung["error"]


COMPILED_PRINTING = """
import numba
@numba.njit
def step(sig, a, b, rho, p, x):
    print("compiled step")
    return 0.0, 0.0, 0.0
X = FeelController(name='x', step=step)
"""


@pytest.mark.slow
def test_a_compiled_printing_plug_in_leaves_run_json_valid(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    path = f"{_module(tmp_path, HEAD + COMPILED_PRINTING, monkeypatch)}:X"
    (tmp_path / "s.toml").write_text(_scenario(path, duration_s=0.1))
    assert main(["run", str(tmp_path / "s.toml"), "--json"]) == 0
    out, err = capfd.readouterr()
    assert json.loads(out)["episode"]["controller"] == path
    assert err.count("compiled step") == 100  # one per sample, all on stderr
