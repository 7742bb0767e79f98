import math
from pathlib import Path

import numpy as np
import pytest

from sbw_eval.batch.runner import run_scenario
from sbw_eval.errors import ConfigFileError
from scenarios.faults import FaultSpec, presets, resolve
from scenarios.schema import scenario_from_dict
from scenarios.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[2]

BASE = {
    "name": "f",
    "env": "road",
    "duration_s": 6.0,
    "speed": {"kph": 35.0},
    "segments": [{"length_m": 1600.0, "surface": "dry"}],
    "driver": {
        "name": "model-based",
        "params": {"weave_amplitude_rad": 0.8, "weave_frequency_hz": 0.5},
    },
}


def test_every_preset_builds_and_only_nominal_is_nominal():
    table = presets()
    assert len(table) >= 10
    for name, spec in table.items():
        assert spec.build().is_nominal == (name == "nominal")


def test_aux_sensor_preset_is_half_a_degree_at_200_hz():
    f = presets()["aux_sensor"].build().hand_wheel_sensor
    assert f.resolution_rad == pytest.approx(math.radians(0.5)) and f.period_samples == 5


@pytest.mark.parametrize(
    "faults, key",
    [
        ("wobbly", "wobbly"),
        ({"hand_wheel_sensor": {"sample_rate_hz": 300}}, "sample_rate_hz"),
        ({"hand_wheel_sensor": {"dropout_probability": 1.5}}, "dropout_probability"),
        ({"hand_wheel_sensor": {"noise_std_deg": -1.0}}, "noise_std_deg"),
        ({"actuators": {"torque_limit_nm": 0.0}}, "torque_limit_nm"),
        ({"actuators": {"warp": 1}}, "warp"),
    ],
)
def test_bad_faults_in_a_scenario_name_the_key(faults, key):
    with pytest.raises(ConfigFileError, match=key):
        scenario_from_dict({**BASE, "faults": faults}, "s.toml")


def test_nominal_faults_reproduce_the_fault_free_run_exactly():
    plain = run_scenario(scenario_from_dict(BASE), "a")
    nominal = run_scenario(scenario_from_dict({**BASE, "faults": "nominal"}), "a")
    inline = run_scenario(scenario_from_dict({**BASE, "faults": {"seed": 7}}), "a")
    np.testing.assert_array_equal(plain.history.samples, nominal.history.samples)
    np.testing.assert_array_equal(plain.history.samples, inline.history.samples)


def test_the_auxiliary_sensor_shows_in_the_segment_table():
    ok = run_scenario(scenario_from_dict(BASE), "a").segments.iloc[0]
    aux = run_scenario(scenario_from_dict({**BASE, "faults": "aux_sensor"}), "b").segments.iloc[0]
    fixed = run_scenario(
        scenario_from_dict({**BASE, "faults": "aux_sensor", "controller": "proposed-no-update"}),
        "c",
    ).segments.iloc[0]
    assert aux["faults"] == "aux_sensor" and ok["faults"] == "nominal"
    assert aux["min_margin_5_35"] < ok["min_margin_5_35"]
    assert aux["min_margin_5_35"] >= -1e-9  # the update keeps (5.35) on the passive side
    # the fixed design keeps the nominal sensor's γ: less margin on the coarse sensor
    # (negative with stricter E_F bounds: tests/sbw_eval/stack/test_faults.py)
    assert fixed["min_margin_5_35"] < ok["min_margin_5_35"]


def test_the_auxiliary_fallback_moves_gamma_during_the_run():
    f = presets()["aux_fallback"].build().hand_wheel_sensor
    assert f.from_s == 10.0 and f.period_samples == 5 and f.switches
    run = run_scenario(
        scenario_from_dict({**BASE, "duration_s": 14.0, "faults": "aux_fallback"}), "d"
    )
    gamma = run.history.column("gamma")
    t = run.history.time_s
    assert gamma[t < 10.0].max() == gamma[t < 10.0].min() == pytest.approx(0.92)
    assert gamma[t > 10.1].max() == gamma[t > 10.1].min() == pytest.approx(0.85)


def test_inline_faults_round_trip_through_toml():
    import tomllib

    from scenarios.schema import scenario_to_toml

    s = scenario_from_dict({**BASE, "faults": {"seed": 3, "hand_wheel_sensor": {"bias_deg": 1.0}}})
    assert isinstance(s.faults, FaultSpec) and s.faults_label == "custom"
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(s))) == s


def test_faults_sweep_expands_every_preset():
    _, runs = load_sweep(ROOT / "scenarios" / "sweeps" / "faults.toml")
    assert {r.scenario.faults_label for r in runs} == set(presets())
    assert len({r.run_id for r in runs}) == len(runs)


def test_resolve_accepts_names_and_tables():
    assert resolve("nominal") == presets()["nominal"]
    assert resolve({"seed": 1}).seed == 1
