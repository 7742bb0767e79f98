"""The shipped catalogue: provenance, test pads, feasible friction step."""

import glob
import tomllib
from pathlib import Path

import pytest

from sbw_eval.errors import ConfigFileError
from scenarios.schema import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[2]
CATALOGUE = sorted(glob.glob(str(ROOT / "scenarios" / "catalogue" / "*.toml")))
RETURN_WINDOW_S = 4.0

GOOD = {
    "name": "t",
    "env": "road",
    "duration_s": 5.0,
    "speed": {"kph": 50.0},
    "segments": [{"length_m": 100.0, "surface": "dry"}],
}


@pytest.mark.parametrize("path", CATALOGUE, ids=lambda p: Path(p).stem)
def test_every_catalogue_file_states_its_provenance(path):
    s = load_scenario(path)
    assert s.reproduces is not None
    assert s.reproduces == "ours" or s.reproduces.startswith("dissertation 7.")
    if Path(path).stem.startswith("vt"):
        n = Path(path).stem[2]
        assert s.reproduces.startswith(f"dissertation 7.3: vehicle test case {n}")


@pytest.mark.parametrize("path", CATALOGUE, ids=lambda p: Path(p).stem)
def test_hands_off_scenarios_hold_the_whole_return_window_on_a_test_pad(path):
    s = load_scenario(path)
    if s.driver.name != "hands-off":
        return
    assert s.test_pad
    assert s.duration_s > float(s.driver.params["release_s"]) + RETURN_WINDOW_S


def test_friction_step_is_on_a_straight():
    s = load_scenario(ROOT / "scenarios" / "catalogue" / "sim_friction_step.toml")
    assert s.reproduces == "ours"
    assert s.sections is not None and all(x.curvature_1pm == 0.0 for x in s.sections)
    assert sum(x.length_m for x in s.sections) >= sum(x.length_m or 0.0 for x in s.segments)


@pytest.mark.parametrize(
    ("update", "key"),
    [
        ({"reproduces": "7.2"}, "reproduces"),
        ({"reproduces": ""}, "reproduces"),
        ({"env": "sumo", "segments": [{"surface": "dry"}], "test_pad": True}, "test_pad"),
    ],
)
def test_bad_provenance_and_test_pad_are_named(update, key):
    with pytest.raises(ConfigFileError, match=key):
        scenario_from_dict({**GOOD, **update})


def test_provenance_and_test_pad_round_trip():
    s = scenario_from_dict({**GOOD, "reproduces": "ours", "test_pad": True})
    assert s.reproduces == "ours" and s.test_pad
    assert tomllib.loads("reproduces = 'dissertation 7.2: x'")["reproduces"].startswith("diss")
