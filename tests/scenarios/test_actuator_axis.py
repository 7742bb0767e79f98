"""The actuator key of scenario files and the actuators axis of sweeps."""

from pathlib import Path

import pytest

from sbw_eval.errors import ConfigFileError
from scenarios.sweep import load_sweep

CATALOGUE = Path(__file__).resolve().parents[2] / "scenarios" / "catalogue"


def _sweep(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(
        f'name = "a"\nscenarios = ["{CATALOGUE / "road_surface.toml"}"]\n'
        f'surfaces = ["dry"]\n{extra}'
    )
    return path


def test_the_actuators_axis_multiplies_the_runs_and_keeps_direct_ids(tmp_path):
    _, plain = load_sweep(_sweep(tmp_path, ""))
    _, runs = load_sweep(_sweep(tmp_path, 'actuators = ["direct", "geared", "mr-damper"]\n'))
    assert [r.scenario.actuator for r in runs] == ["direct", "geared", "mr-damper"]
    assert runs[0].run_id == plain[0].run_id  # the default adds nothing to the id
    assert "geared" in runs[1].run_id and runs[1].run_id != runs[0].run_id
    assert runs[2].row()["actuator"] == "mr-damper"


def test_an_unknown_actuator_is_rejected_naming_the_allowed(tmp_path):
    with pytest.raises(ConfigFileError, match="unknown actuator"):
        load_sweep(_sweep(tmp_path, 'actuators = ["hydraulic"]\n'))
