import json

import pytest

from sbw_eval.cli import main
from tests.support import CATALOGUE, SMOKE_SWEEP


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_passivity_json_contract(capsys):
    code, out, _ = run(
        capsys,
        "passivity",
        "--B-m",
        "0.012",
        "--K-m",
        "1.4",
        "--F-m",
        "0.35",
        "--k-f",
        "0.15",
        "--gamma",
        "0.93",
        "--json",
    )
    assert code == 0
    d = json.loads(out)
    assert {"passive", "margin_5_33a", "margin_5_34a", "margin_5_34b", "e_f"} <= set(d)
    assert d["passive"] is True
    # the whole-loop verdict (docs/rack-loop.md, (R.9)): proposed at 35 km/h, 1 kHz rack sensor
    loop = {"loop_verdict", "loop_verdict_reason", "min_rack_loop_margin", "rack_loop_verdict"}
    assert loop <= set(d)
    assert (d["loop_verdict"], d["loop_verdict_reason"]) == ("stable", "")


def test_passivity_json_flags_a_rendering_the_margins_do_not_cover(capsys):
    argv = ("passivity", "--B-m", "0.012", "--K-m", "1.4", "--F-m", "0.35", "--k-f", "0.15",
            "--gamma", "0.93", "--controller", "rack-force", "--json")  # fmt: skip
    code, out, _ = run(capsys, *argv)
    assert code == 0
    d = json.loads(out)
    assert d["passive"] is True and d["rack_loop_verdict"] == "stable"
    assert d["loop_verdict"] == "unstable"
    assert d["loop_verdict_reason"] == (
        "rendering not covered by the passivity analysis (5.33a), (5.35)"
    )
    assert d["min_rack_loop_margin"] > 0.0  # the rack loop's own number


def test_passivity_table_output(capsys):
    code, out, _ = run(
        capsys,
        "passivity",
        "--B-m",
        "0.005",
        "--K-m",
        "33",
        "--F-m",
        "0",
        "--k-f",
        "0",
        "--gamma",
        "0.92",
    )
    assert code == 0 and "fails 5.33a" in out


@pytest.mark.slow
def test_thesis_cases_json_contract(capsys, tmp_path):
    fig = tmp_path / "cases.png"
    code, out, _ = run(capsys, "thesis-cases", "--json", "--figure", str(fig))
    assert code == 0
    rows = json.loads(out)
    assert [r["case"] for r in rows] == ["7.1", "7.2", "7.3", "7.4", "7.5"]
    keys = {
        "passive",
        "margin_5_33a",
        "margin_5_34a",
        "margin_5_34b",
        "e_f",
        "final_angle_deg",
        "tail_peak_to_peak_deg",
        "max_abs_angle_deg",
        "energy_generated_j",
        "diverged",
        "limit_cycle",
        "energy_generated",
    }
    assert all(keys <= set(r) for r in rows)
    assert fig.stat().st_size > 10_000 and fig.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_return_test_json_contract(capsys):
    code, out, _ = run(capsys, "return-test", "--speed-kph", "80", "--json")
    assert code == 0
    d = json.loads(out)
    for m in ("target", "rendered"):
        assert {"overshoot_deg", "remaining_angle_deg"} <= set(d[m])
    assert d["overshoot_ratio"] == pytest.approx(
        d["rendered"]["overshoot_deg"] / d["target"]["overshoot_deg"]
    )
    assert d["remaining_angle_ratio"] > 0


@pytest.mark.slow
def test_fit_writes_table_and_figure(capsys, tmp_path):
    table, fig = tmp_path / "t.json", tmp_path / "f.png"
    code, _out, _ = run(capsys, "fit", "--table-out", str(table), "--figure", str(fig), "--json")
    assert code == 0
    assert json.loads(table.read_text())["speeds_kph"][0] == 10.0
    assert fig.read_bytes()[:4] == b"\x89PNG"


PASSIVE = ("passivity", "--B-m", "0.01", "--K-m", "1", "--F-m", "0", "--k-f", "0")

BAD = [
    (*PASSIVE[:2], "-1", *PASSIVE[3:], "--gamma", "0.9"),
    (*PASSIVE[:2], "nan", *PASSIVE[3:], "--gamma", "0.9"),
    (*PASSIVE, "--gamma", "1.0"),
    (*PASSIVE, "--gamma", "0.9", "--T-s", "0"),
    (*PASSIVE, "--gamma", "0.9", "--resolution-deg", "-0.1"),
    ("return-test", "--speed-kph", "-3"),
    ("return-test", "--speed-kph", "inf"),
    ("thesis-cases", "--duration-s", "0"),
]


@pytest.mark.parametrize("argv", BAD)
def test_bad_cli_input_exits_nonzero_and_names_the_field(capsys, argv):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.startswith("error: ")


def test_bad_input_writes_no_file(capsys, tmp_path):
    fig = tmp_path / "f.png"
    code, _, err = run(capsys, "return-test", "--speed-kph", "-3", "--figure", str(fig))
    assert code == 2 and "speed_kph" in err
    bad_targets = tmp_path / "bad.toml"
    bad_targets.write_text('f_sen_per_dps = 0.2\n[meta]\nvehicle = "x"\nsourcse = ["y"]\n')
    table = tmp_path / "t.json"
    code, _, err = run(
        capsys,
        "fit",
        "--targets",
        str(bad_targets),
        "--table-out",
        str(table),
        "--figure",
        str(fig),
    )
    assert code == 2 and "bad.toml" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


@pytest.mark.slow
def test_demo_writes_tables_and_figures(capsys, tmp_path):
    out = tmp_path / "demo"
    smoke = SMOKE_SWEEP
    code, text, _ = run(capsys, "demo", "--out", str(out), "--sweep", str(smoke))
    assert code == 0 and "7.5" in text
    names = {p.name for p in out.iterdir()}
    assert {"thesis_cases.png", "return_test.png", "thesis_cases.json", "return_test.json",
            "estimate.json", "compare_feel.json", "gamma_sensitivity.json",
            "batch"} <= names  # fmt: skip
    assert len(json.loads((out / "estimate.json").read_text())) == 4
    batch = {p.name for p in (out / "batch").iterdir()}
    assert {"segments.parquet", "episodes.parquet", "report.md", "report.html"} <= batch


@pytest.mark.slow
def test_estimate_json_contract(capsys):
    code, out, _ = run(capsys, "estimate", "--surface", "wet", "--speed-kph", "35", "--json")
    assert code == 0
    d = json.loads(out)
    keys = {"surface", "speed_kph", "true_stiffness_ratio", "estimated_stiffness_ratio",
            "convergence_time_s", "rmse", "controller", "relative_error", "rho_d_final",
            "rho_f_final", "rho_k_final", "rho_d_floor_fraction", "rho_f_floor_fraction",
            "gamma_final", "gamma_changes", "rack_accel_hf_rms_rad_s2", "weave_hz",
            "weave_lat_acc_mps2"}  # fmt: skip
    assert keys <= set(d)
    assert d["controller"] == "proposed"
    assert d["weave_hz"] == 0.3 and d["weave_lat_acc_mps2"] == pytest.approx(0.3 * 9.81)
    assert (
        abs(d["estimated_stiffness_ratio"] - d["true_stiffness_ratio"])
        < 0.1 * d["true_stiffness_ratio"]
    )
    assert d["relative_error"] == pytest.approx(
        (d["estimated_stiffness_ratio"] - d["true_stiffness_ratio"]) / d["true_stiffness_ratio"]
    )
    assert 0.0 <= d["rho_d_floor_fraction"] <= 1.0 and d["gamma_changes"] >= 0


def test_estimate_dry_keeps_the_nominal_feel_for_every_controller(capsys):
    for ctrl in ("proposed", "rack-force", "position-error"):
        code, out, _ = run(
            capsys, "estimate", "--surface", "dry", "--speed-kph", "80", "--controller", ctrl,
            "--duration-s", "20", "--json",
        )  # fmt: skip
        assert code == 0
        d = json.loads(out)
        assert d["controller"] == ctrl
        assert abs(d["relative_error"]) <= 0.05, ctrl
        if ctrl == "proposed":
            assert d["rho_d_final"] >= 0.85 and d["rho_f_final"] >= 0.85
            assert d["rho_d_floor_fraction"] <= 0.05 and d["rho_f_floor_fraction"] <= 0.05
        assert d["gamma_final"] == pytest.approx(0.92)


def test_estimate_refuses_an_unknown_controller(capsys):
    code, _, err = run(
        capsys, "estimate", "--surface", "dry", "--speed-kph", "80", "--controller", "pid"
    )
    assert code == 2 and "controller" in err


def test_gamma_map_json_contract_and_figure(capsys, tmp_path):
    fig = tmp_path / "gamma.png"
    code, out, _ = run(capsys, "gamma-map", "--speed-kph", "80", "--figure", str(fig), "--json")
    assert code == 0 and fig.stat().st_size > 0
    rows = json.loads(out)
    assert [r["gamma"] for r in rows] == pytest.approx([n / 100 for n in range(85, 96)])
    keys = {"gamma", "passive", "max_passive_damping_nms_per_rad", "effective_damping"}
    assert all(keys <= set(r) for r in rows)
    b = [r["max_passive_damping_nms_per_rad"] for r in rows]
    assert 0 < b.index(max(b)) < len(b) - 1  # strictly inside 0.85 … 0.95
    assert sum(r["selected"] for r in rows) == 1
    code, out, _ = run(
        capsys, "gamma-map", "--speed-kph", "80", "--max-rate", "15", "--max-accel", "50", "--json"
    )
    b = [r["max_passive_damping_nms_per_rad"] for r in json.loads(out)]
    assert b.index(max(b)) == 0


@pytest.mark.slow
def test_thesis_cases_reversal_json(capsys):
    code, out, _ = run(capsys, "thesis-cases", "--excitation", "reversal", "--json")
    assert code == 0
    rows = {r["case"]: r for r in json.loads(out)}
    assert rows["7.4"]["energy_generated"] and not rows["7.1"]["energy_generated"]
    assert all(r["excitation"] == "reversal" for r in rows.values())


@pytest.mark.slow
def test_bench_json_contract(capsys):
    code, out, _ = run(capsys, "bench", "--batch", "2", "--kernel-only", "--json")
    assert code == 0
    d = json.loads(out)
    keys = {"reference_rtf", "compiled_rtf", "batched_rtf", "kernel_cpu_ns_per_sample",
            "kernel_wall_ns_per_sample", "batched_cpu_ns_per_sample"}  # fmt: skip
    assert keys | {"compiled_over_reference"} <= set(d)
    assert all(d[k] > 0 for k in keys)
    by_process = d["kernel_cpu_ns_per_sample_by_process"]  # one figure per fresh process
    assert len(by_process) == 5 and d["kernel_cpu_ns_per_sample"] == sorted(by_process)[2]


@pytest.mark.parametrize(
    "argv, field",
    [
        (("estimate", "--surface", "mud", "--speed-kph", "50"), "surface"),
        (("estimate", "--surface", "dry", "--speed-kph", "5"), "speed_kph"),
        (("estimate", "--surface", "dry", "--speed-kph", "nan"), "speed_kph"),
        (
            ("estimate", "--surface", "dry", "--speed-kph", "50", "--weave-lat-acc-mps2", "0"),
            "weave_lat_acc_mps2",
        ),
        (
            ("estimate", "--surface", "dry", "--speed-kph", "50", "--weave-lat-acc-mps2", "nan"),
            "weave_lat_acc_mps2",
        ),
        (
            ("estimate", "--surface", "dry", "--speed-kph", "50", "--weave-lat-acc-mps2", "20"),
            "weave_lat_acc_mps2",
        ),
        (("bench", "--batch", "0"), "--batch"),
    ],
)
def test_bad_road_side_cli_input(capsys, argv, field):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == "" and field in err


@pytest.mark.slow
def test_compare_feel_json_contract_and_the_proposed_controller_is_smoothest(capsys):
    code, out, _ = run(capsys, "compare-feel", "--scenario", "gravel", "--json")
    assert code == 0
    d = json.loads(out)
    assert set(d) >= {"proposed", "rack-force", "position-error"}
    keys = {"torque_gradient_nm_per_deg", "hysteresis_nm", "hf_torque_rms_nm"}
    assert all(keys <= set(v) for v in d.values())
    grads = [v["torque_gradient_nm_per_deg"] for v in d.values()]
    assert max(grads) <= 1.1 * min(grads)  # equal low-frequency feel
    p = d["proposed"]["hf_torque_rms_nm"]
    assert p < d["rack-force"]["hf_torque_rms_nm"] and p < d["position-error"]["hf_torque_rms_nm"]


def test_compare_feel_rejects_unknown_scenario(capsys):
    code, out, err = run(capsys, "compare-feel", "--scenario", "mud")
    assert code == 2 and out == "" and "scenario" in err


# at 80 km/h on dry: the lane keepers and gentle manoeuvres stay on the 3.5 m lane for 3 s;
# the default weave (0.3 rad) and torque step (1 N·m) take the car off it
STAYS_ON_ROAD = {
    "weave": False,
    "transition": True,
    "hands-off": True,
    "step": False,
    "lane-change": True,
    "model-based": True,
}


@pytest.mark.parametrize("driver", sorted(STAYS_ON_ROAD))
def test_drive_json_contract_for_every_named_driver(capsys, driver):
    argv = ("drive", "--env", "sbw/Road-v0", "--driver", driver, "--duration-s", "3", "--json")
    code, out, _ = run(capsys, *argv)
    assert code == 0
    d = json.loads(out)
    keys = {
        "env",
        "driver",
        "requested_duration_s",
        "duration_s",
        "end_reason",
        "collided",
        "left_road",
        "max_abs_lateral_offset_m",
        "segments",
    }
    assert keys <= set(d)
    assert not d["diverged"] and d["left_road"] is not STAYS_ON_ROAD[driver]
    assert d["requested_duration_s"] == 3.0
    if STAYS_ON_ROAD[driver]:
        assert d["duration_s"] == pytest.approx(3.0) and d["end_reason"] == "duration"
    else:
        assert d["duration_s"] < 3.0 and d["max_abs_lateral_offset_m"] > 2.75
        assert d["end_reason"] == "left_road"
    assert all(
        {"mu", "true_stiffness_ratio", "estimated_stiffness_ratio"} <= set(s) for s in d["segments"]
    )


@pytest.mark.parametrize("env_id", ["sbw/Highway-v0", "sbw/Sumo-v0"])
def test_drive_json_in_traffic(capsys, env_id):
    argv = ("drive", "--env", env_id, "--surface", "wet", "--duration-s", "4", "--json")
    code, out, _ = run(capsys, *argv)
    assert code == 0
    d = json.loads(out)
    assert d["env"] == env_id and d["duration_s"] == pytest.approx(4.0)
    assert d["end_reason"] == "duration" and d["requested_duration_s"] == 4.0
    assert not d["collided"] and not d["left_road"] and d["max_abs_lateral_offset_m"] < 0.75
    assert {s["mu"] for s in d["segments"]} == {0.5}


@pytest.mark.parametrize(
    "argv, field",
    [
        (("drive", "--env", "sbw/Nowhere-v0"), "env"),
        (("drive", "--driver", "policy:/no/such/model.zip"), "policy"),
        (("drive", "--driver", "robot"), "driver"),
        (("drive", "--surface", "lava"), "surface"),
        (("drive", "--speed-kph", "500"), "speed_kph"),
    ],
)
def test_bad_drive_input(capsys, argv, field):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == "" and field in err


def test_run_record_says_where_the_friction_came_from(capsys):
    scenario = CATALOGUE / "sim_return_80.toml"
    code, out, _ = run(capsys, "run", str(scenario), "--json")
    assert code == 0
    assert json.loads(out)["episode"]["friction_source"] == "scenario segments"


@pytest.mark.slow
def test_return_test_for_a_controller_and_actuator_adds_converged(capsys):
    code, out, _ = run(
        capsys, "return-test", "--speed-kph", "80", "--controller", "proposed",
        "--actuator", "mr-damper", "--json",
    )  # fmt: skip
    assert code == 0
    d = json.loads(out)
    assert {"speed_kph", "gamma", "target", "rendered", "overshoot_ratio"} <= set(d)
    assert d["controller"] == "proposed" and d["actuator"] == "mr-damper"
    assert d["converged"] is False  # the damper cannot bring the wheel back
    code, _, err = run(capsys, "return-test", "--actuator", "geared")
    assert code == 2 and "--controller" in err


@pytest.mark.slow
def test_flip_test_json_contract(capsys):
    code, out, _ = run(capsys, "flip-test", "--speed-kph", "70", "--controller", "admittance",
                       "--json")  # fmt: skip
    assert code == 0
    d = json.loads(out)
    assert {"overshoot_deg", "settling_time_s", "peak_torque_nm", "converged"} <= set(d)
    code, _, err = run(capsys, "flip-test", "--controller", "nonsense:X")
    assert code == 2 and "controller" in err
