"""One command line: batch axis overrides, drive's controller and actuator, help from registries."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from sbw_eval.batch.layout import AXIS_OVERRIDES, CONTROLLERS_FILE, manifest_path
from sbw_eval.cli import build_parser, main
from sbw_eval.cli.batch_runs import axis_overrides
from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.stack.actuators import ACTUATORS
from sbw_eval.stack.controllers.builtin import BUILT_INS
from sbw_eval.surfaces import SURFACES
from scenarios.sweep import load_sweep
from tests.support import REPO_ROOT as ROOT
from tests.support import SMOKE_SWEEP as SMOKE

PLUGIN = "examples.custom_controller.spring_damper:SPRING_DAMPER"


def _help(command: str) -> str:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sub.choices[command].format_help()  # type: ignore[attr-defined]


@pytest.mark.slow
def test_help_texts_list_every_registered_choice() -> None:
    for command in ("estimate", "drive", "flip-test", "return-test", "compare-feel", "batch"):
        text = "".join(_help(command).split())  # argparse wraps at hyphens too
        for name in BUILT_INS:
            assert name in text, (command, name)
    for command in ("drive", "estimate", "batch"):
        text = "".join(_help(command).split())  # argparse wraps at hyphens too
        assert all(s in text for s in SURFACES), command
    assert all(a in "".join(_help("drive").split()) for a in ACTUATORS)


@pytest.mark.slow
def test_axis_overrides_replace_the_sweep_axes() -> None:
    args = build_parser().parse_args(
        ["batch", str(SMOKE), "--out", "x", "--surfaces", "ice", "--controllers",
         f"proposed,{PLUGIN}", "--seeds", "3,4", "--speeds-kph", "60"]
    )  # fmt: skip
    overrides = axis_overrides(args)
    assert overrides == {
        "surfaces": ["ice"], "speeds_kph": [60.0], "controllers": ["proposed", PLUGIN],
        "seeds": [3, 4],
    }  # fmt: skip
    _, runs = load_sweep(SMOKE, overrides)
    assert {r.surface for r in runs} == {"ice"}
    assert {r.scenario.controller for r in runs} == {"proposed", PLUGIN}
    assert {r.scenario.seed for r in runs} == {3, 4}
    assert len(runs) == 2 * 2 * 2  # two scenarios × two controllers × two seeds


@pytest.mark.slow
@pytest.mark.parametrize(
    ("flag", "value", "match"),
    [("--surfaces", "lava", "surface"), ("--seeds", "x", "--seeds"),
     ("--controllers", "nobody", "controller"), ("--speeds-kph", "5", "speeds_kph")],
)  # fmt: skip
def test_bad_axis_values_are_refused_before_anything_runs(
    tmp_path: Path, flag: str, value: str, match: str
) -> None:
    args = build_parser().parse_args(["batch", str(SMOKE), "--out", str(tmp_path / "o"), flag,
                                      value])  # fmt: skip
    with pytest.raises((ConfigFileError, ParameterError), match=match):
        load_sweep(SMOKE, axis_overrides(args))
    assert main(["batch", str(SMOKE), "--out", str(tmp_path / "o"), flag, value]) == 2
    assert not (tmp_path / "o").exists()


def test_drive_and_estimate_refuse_an_unknown_controller(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["drive", "--controller", "nobody", "--duration-s", "1"]) == 2
    assert main(["drive", "--actuator", "belt", "--duration-s", "1"]) == 2
    assert main(["estimate", "--surface", "dry", "--speed-kph", "50", "--controller",
                 "no.such.module:X"]) == 2  # fmt: skip
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3 and all(line.startswith("error: ") for line in lines)


@pytest.mark.slow
def test_a_plugin_on_a_catalogue_sweep_is_named_by_its_declared_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)  # the plug-in's package is imported from the project root
    out = tmp_path / "batch"
    status = main(["batch", str(SMOKE), "--out", str(out), "--surfaces", "ice",
                   "--controllers", PLUGIN, "--json"])  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert status == 0 and summary["runs"] == 2 and summary["failed"] == 0
    declared = json.loads((out / CONTROLLERS_FILE).read_text(encoding="utf-8"))
    assert declared[PLUGIN]["name"] == "spring-damper"
    assert declared[PLUGIN]["renders_steering_model"] is False
    manifest = json.loads(manifest_path(out).read_text(encoding="utf-8"))
    assert AXIS_OVERRIDES in manifest and CONTROLLERS_FILE in manifest
    axes = json.loads((out / AXIS_OVERRIDES).read_text(encoding="utf-8"))
    assert axes == {"surfaces": ["ice"], "controllers": [PLUGIN]}
    assert main(["report", str(out), "--reference", "spring-damper"]) == 0
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "| spring-damper |" in md and f"| {PLUGIN} |" not in md
    seg = pd.read_parquet(out / "segments.parquet")
    assert set(seg["surface"]) == {"ice"}
