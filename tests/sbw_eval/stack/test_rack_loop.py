"""The sampled rack-loop margin (sbw_eval.stack.rack_loop, docs/rack-loop.md)."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from sbw_eval.cli import main
from sbw_eval.errors import ParameterError
from sbw_eval.stack import rack_loop
from sbw_eval.stack.controllers.builtin import PROPOSED
from sbw_eval.stack.faults import Faults, SensorFault
from sbw_eval.stack.rack_loop import (
    RENDERING_NOT_COVERED,
    RackLoopBounds,
    RackLoopDesign,
    analyze_rack_loop,
    cli_rack_loop,
    decay_rate_per_s,
    judge_loop,
    min_margin_over_speeds,
    period_map,
    plant_zoh,
    rack_loop_verdict,
    schedule_rack_gains,
    spectral_radius,
)
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.studies.rack_loop_grid import CONTROLLERS, GridPoint, confusion, grid, run_grid
from sbw_eval.studies.road_estimate import study_config

CERTIFIED_PLUGIN = replace(PROPOSED, name="certified-plugin")
"""A plug-in (by import path) that declares it renders the steering model."""
HERE = "tests.sbw_eval.stack.test_rack_loop"

PASSIVITY = ["passivity", "--B-m", "0.012", "--K-m", "1.4", "--F-m", "0.35", "--k-f", "0.15",
             "--gamma", "0.93"]  # fmt: skip


def design(period: int = 1, controller: str = "proposed", **smc: float) -> RackLoopDesign:
    cfg = study_config(controller)
    cfg = replace(cfg, smc=replace(cfg.smc, **smc), faults=Faults(rack_sensor=SensorFault(
        period_samples=period)))  # fmt: skip
    return RackLoopDesign.from_config(cfg)


def test_zoh_of_a_free_inertia_is_the_closed_form():
    # M θ̈ = T: θ⁺ = θ + T ω + T² u / (2M), ω⁺ = ω + T u / M  (R.4)
    phi, gam = plant_zoh(0.05, 0.0, 0.0, 1e-3)
    np.testing.assert_allclose(phi, [[1.0, 1e-3], [0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(gam, [1e-6 / 0.1, 1e-3 / 0.05], rtol=1e-12)


def test_zoh_of_a_damped_inertia_is_the_closed_form():
    # M θ̈ + b θ̇ = T: ω⁺ = e^{-bT/M} ω + (1 − e^{-bT/M}) u / b
    m, b, t = 0.05, 0.3, 1e-3
    phi, gam = plant_zoh(m, b, 0.0, t)
    a = math.exp(-b * t / m)
    assert phi[1, 1] == pytest.approx(a, rel=1e-12)
    assert gam[1] == pytest.approx((1 - a) / b, rel=1e-12)


def test_decay_rate_is_the_log_of_the_radius_per_period():
    assert decay_rate_per_s(math.exp(-0.004), 0.004) == pytest.approx(1.0)
    assert decay_rate_per_s(1.0, 1e-3) == 0.0
    assert decay_rate_per_s(0.0, 1e-3) == math.inf


def test_the_adaptive_mode_scales_with_theta0_squared_over_rho():
    # k̃ enters the torque with θ0 and is driven with θ0/ρ: (θ0, ρ) and (2θ0, 4ρ) are similar
    a = spectral_radius(period_map(design(4, adaptation_rho=0.5), 10.0, 0.8))
    b = spectral_radius(period_map(design(4, adaptation_rho=2.0), 10.0, 1.6))
    assert a == pytest.approx(b, rel=1e-9)


def test_without_adaptation_gain_the_k_mode_is_left_out():
    assert period_map(design(), 10.0, 0.0).shape == (4, 4)
    assert period_map(design(), 10.0, 0.5).shape == (5, 5)
    assert period_map(design(controller="position-error"), 10.0, 0.5).shape == (4, 4)


def test_a_slower_sensor_has_less_margin_and_turns_unstable():
    v = 35.0 / 3.6
    margins = [analyze_rack_loop(design(n), v).margin_per_s for n in (1, 2, 4)]
    assert margins[0] > margins[1] > margins[2]
    assert margins[0] > 0.0 > margins[2]
    assert analyze_rack_loop(design(4), v).verdict == "unstable"
    assert analyze_rack_loop(design(1), v).verdict == "stable"


def test_slower_adaptation_stabilises_the_500_hz_loop_but_not_the_250_hz_one():
    v = 35.0 / 3.6
    assert analyze_rack_loop(design(2, adaptation_rho=5.0), v).verdict == "stable"
    # at 250 Hz the filter's lag alone (γ = 0.85 per update) is too much: (R.8) shortens it
    assert analyze_rack_loop(design(4, adaptation_rho=50.0), v).verdict == "unstable"


def test_schedule_leaves_the_nominal_sensor_alone():
    cfg = study_config("proposed")
    assert schedule_rack_gains(cfg, 20 / 3.6) is cfg


@pytest.mark.parametrize("speed_kph", [20.0, 35.0, 80.0])
def test_schedule_makes_the_250_hz_loop_stable_by_design(speed_kph):
    cfg = GridPoint(controller="proposed", rate_hz=250, resolution_deg=0.1, speed_kph=speed_kph,
                    surface="dry").config()  # fmt: skip
    before = analyze_rack_loop(RackLoopDesign.from_config(cfg), speed_kph / 3.6)
    sched = schedule_rack_gains(cfg, speed_kph / 3.6)
    after = analyze_rack_loop(RackLoopDesign.from_config(sched), speed_kph / 3.6)
    assert after.verdict == "stable"
    assert sched.rack.iir_gamma == pytest.approx(cfg.rack.iir_gamma**4)  # (R.8)
    assert sched.smc.adaptation_rho >= cfg.smc.adaptation_rho
    if before.verdict == "unstable" and speed_kph < 50.0:
        assert sched.smc.adaptation_rho > cfg.smc.adaptation_rho


def test_schedule_keeps_a_loop_it_cannot_mend_flagged():
    cfg = GridPoint(controller="proposed", rate_hz=10, resolution_deg=0.1, speed_kph=35.0,
                    surface="dry").config()  # fmt: skip
    sched = schedule_rack_gains(cfg, 35 / 3.6)
    assert analyze_rack_loop(RackLoopDesign.from_config(sched), 35 / 3.6).verdict == "unstable"


def test_operating_steer_follows_the_bicycle_model_and_its_cap():
    d = design()
    assert d.operating_steer_rad(20 / 3.6) > d.operating_steer_rad(50 / 3.6) > 0.0
    capped = replace(d, bounds=RackLoopBounds(max_rack_steer_rad=1.0))
    assert capped.operating_steer_rad(5.0) == 1.0


def test_speed_range_takes_the_least_margin():
    d = design(4)
    lo, hi = 20 / 3.6, 80 / 3.6
    worst = min(analyze_rack_loop(d, v).margin_per_s for v in np.linspace(lo, hi, 9))
    assert min_margin_over_speeds(d, lo, hi).margin_per_s == worst
    with pytest.raises(ParameterError, match="speed_max_mps"):
        min_margin_over_speeds(d, hi, lo)


@pytest.mark.parametrize(
    ("field", "value"),
    [("period_samples", 0), ("resolution_rad", 0.0), ("resolution_rad", math.nan)],
)
def test_design_rejects_bad_sensors(field, value):
    with pytest.raises(ParameterError, match=field):
        replace(design(), **{field: value})


def test_cli_rack_loop_matches_the_design():
    res = cli_rack_loop(0.004, 0.1, 20.0)
    assert res.verdict == "unstable" and res.margin_per_s < 0.0
    assert res.reason == f"rack loop margin {res.margin_per_s:.1f} 1/s"


# --- the whole-loop verdict (R.9) ---------------------------------------------------------


def test_proposed_is_certified_and_stable_where_its_rack_loop_is():
    d = design(1, "proposed")
    assert d.rendering_certified
    whole = judge_loop(d, analyze_rack_loop(d, 50 / 3.6))
    assert whole.verdict == "stable" and whole.reason == "" and whole.margin_per_s > 0.0


@pytest.mark.parametrize("controller", ["rack-force", "position-error"])
def test_a_baseline_is_flagged_for_its_rendering_with_its_margin_unchanged(controller):
    d = design(1, controller)
    assert not d.rendering_certified
    rack = analyze_rack_loop(d, 50 / 3.6)
    whole = judge_loop(d, rack)
    assert rack.verdict == "stable"  # the rack loop alone is stable ...
    assert whole.verdict == "unstable"  # ... its rendering is certified by nothing
    assert whole.reason == RENDERING_NOT_COVERED
    assert whole.margin_per_s == rack.margin_per_s
    # the margin is the one the certified design of the same rack loop has
    same = replace(d, rendering_certified=True)
    assert analyze_rack_loop(same, 50 / 3.6).margin_per_s == rack.margin_per_s


def test_both_reasons_are_joined():
    d = design(4, "rack-force")
    whole = judge_loop(d, analyze_rack_loop(d, 20 / 3.6))
    margin = f"rack loop margin {whole.margin_per_s:.1f} 1/s"
    assert whole.verdict == "unstable" and whole.reason == f"{margin}; {RENDERING_NOT_COVERED}"
    assert whole.reasons == (margin, RENDERING_NOT_COVERED)


def test_no_speed_is_unstable_with_its_reason():
    whole = judge_loop(design(), None)
    assert whole.verdict == "unstable" and math.isnan(whole.margin_per_s)
    assert "not judged" in whole.reason


@pytest.mark.parametrize(
    ("controller", "certified"),
    [("tests.sbw_eval.stack.plugin_fixture:RACK_FORCE_CLONE", False),  # the default flag
     (f"{HERE}:CERTIFIED_PLUGIN", True)],
)  # fmt: skip
def test_a_plugin_follows_its_own_declared_flag(controller, certified):
    d = RackLoopDesign.from_config(SbwConfig(controller=controller))
    assert d.rendering_certified is certified
    whole = judge_loop(d, analyze_rack_loop(d, 50 / 3.6))
    assert (whole.verdict == "stable") is certified
    assert (RENDERING_NOT_COVERED in whole.reason) is not certified


def test_a_rendering_flag_that_is_not_a_bool_is_refused_where_it_is_declared():
    # one line naming the field, as for the controller's other flags
    with pytest.raises(ParameterError, match="renders_steering_model"):
        replace(PROPOSED, name="misdeclared", renders_steering_model="yes")


def test_design_rejects_a_flag_that_is_not_a_bool():
    with pytest.raises(ParameterError, match="rendering_certified"):
        replace(design(), rendering_certified="yes")


def test_the_runner_warning_says_why(caplog, monkeypatch):
    monkeypatch.setattr(rack_loop, "_RENDERING_SAID", set())
    cfg = study_config("position-error")
    with caplog.at_level("WARNING", logger="sbw_eval"):
        d = rack_loop_verdict(cfg, 50 / 3.6, "pe-run")
        rack_loop_verdict(cfg, 50 / 3.6, "pe-run-2")  # a rendering: said once per controller
    assert not d.rendering_certified
    (record,) = [r for r in caplog.records if "pe-run" in r.getMessage()]
    assert RENDERING_NOT_COVERED in record.getMessage()
    caplog.clear()
    slow = replace(
        cfg,
        faults=Faults(rack_sensor=SensorFault(period_samples=4, resolution_rad=np.deg2rad(0.2))),
    )
    with caplog.at_level("WARNING", logger="sbw_eval"):
        for name in ("slow-1", "slow-2"):  # an unstable rack loop: said before every run
            rack_loop_verdict(slow, 20 / 3.6, name)
    said = [r.getMessage() for r in caplog.records]
    assert all(any(name in m for m in said) for name in ("slow-1", "slow-2"))
    assert "rack loop margin" in said[-1]
    caplog.clear()
    with caplog.at_level("WARNING", logger="sbw_eval"):
        rack_loop_verdict(study_config("proposed"), 50 / 3.6, "p-run")
    assert not [r for r in caplog.records if "p-run" in r.getMessage()]


def test_passivity_json_gives_the_reason(capsys):
    argv = [*PASSIVITY, "--rack-sensor-period-s", "0.001", "--rack-resolution-deg", "0.1",
            "--speed-kph", "50", "--json"]  # fmt: skip
    assert main([*argv, "--controller", "rack-force"]) == 0
    d = json.loads(capsys.readouterr()[0])
    assert d["loop_verdict"] == "unstable"
    assert d["loop_verdict_reason"] == RENDERING_NOT_COVERED
    assert d["rack_loop_verdict"] == "stable" and d["min_rack_loop_margin"] > 0.0
    assert main([*argv, "--controller", "proposed"]) == 0
    d = json.loads(capsys.readouterr()[0])
    assert d["loop_verdict"] == "stable" and d["loop_verdict_reason"] == ""
    assert main([*argv[:-1], "--controller", "position-error"]) == 0
    out = capsys.readouterr()[0]
    assert "loop_verdict_reason" in out and "rendering not covered" in out


def test_passivity_prints_the_rack_loop(capsys):
    code = main([*PASSIVITY, "--rack-sensor-period-s", "0.004", "--rack-resolution-deg", "0.1",
                 "--speed-kph", "20", "--json"])  # fmt: skip
    out, _ = capsys.readouterr()
    assert code == 0
    d = json.loads(out)
    assert d["passive"] is True  # the hand-wheel chain alone says passive ...
    assert d["loop_verdict"] == "unstable"  # ... the rack loop does not
    assert d["min_rack_loop_margin"] < 0.0
    assert d["loop_verdict_reason"] == f"rack loop margin {d['min_rack_loop_margin']:.1f} 1/s"
    assert main(PASSIVITY) == 0
    out, _ = capsys.readouterr()
    assert "min_rack_loop_margin" in out


@pytest.mark.parametrize(
    ("option", "value"),
    [("--rack-sensor-period-s", "0"), ("--rack-sensor-period-s", "-0.001"),
     ("--rack-sensor-period-s", "0.0025"), ("--rack-sensor-period-s", "inf"),
     ("--rack-resolution-deg", "0"), ("--rack-resolution-deg", "-0.1"),
     ("--rack-resolution-deg", "nan"), ("--speed-kph", "nan")],
)  # fmt: skip
def test_passivity_rejects_bad_rack_sensors(capsys, option, value):
    code = main([*PASSIVITY, option, value])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"error: {option}:")


@pytest.mark.slow
def test_fast_subset_has_no_false_stable():
    points = [
        p for p in grid(controllers=("proposed",), rates_hz=(1000, 250), resolutions_deg=(0.1,),
                        speeds_kph=(20.0, 50.0), surfaces=("dry",))
        if (p.rate_hz, p.speed_kph) in ((250, 20.0), (1000, 50.0))
    ]  # fmt: skip
    table = run_grid(points, duration_s=4.0)
    bad = table[table.rate_hz == 250].iloc[0]
    good = table[table.rate_hz == 1000].iloc[0]
    assert bad.loop_verdict == "unstable" and bad.rack_lost and bad.broke
    assert good.loop_verdict == "stable" and not good.rack_lost and not good.broke
    assert (table.segment_loop_verdict == table.loop_verdict).all()


def test_the_scheduled_250_hz_loop_tracks():
    points = grid(controllers=("proposed",), rates_hz=(250,), resolutions_deg=(0.2,),
                  speeds_kph=(35.0,), surfaces=("wet",), scheduled=True)  # fmt: skip
    row = run_grid(points, duration_s=4.0).iloc[0]
    assert row.loop_verdict == "stable"
    assert row.max_tracking_error_deg <= 2.0
    assert row.torque_gradient_nm_per_deg > 0.0


@pytest.mark.slow
@pytest.mark.parametrize("scheduled", [False, True])
def test_grid_has_no_false_stable_rack_loop(scheduled):
    # every configuration of docs/rack-loop.md's table: a run whose rack loses the wheel
    # (tracking past 5 deg or divergence) was called unstable before it ran
    table = run_grid(grid(scheduled=scheduled), duration_s=8.0)
    c = confusion(table, "rack_lost")
    assert c["stable_broke"] == 0, table[(table.loop_verdict == "stable") & table.rack_lost]
    assert c["stable_held"] > 0
    # and no run of any controller called stable breaks (the criterion: no energy
    # above the tolerance, no negative gradient): proposed by the passive update
    # (docs/rack-loop.md, (U.1)-(U.6)), the baselines because the whole-loop verdict (R.9)
    # does not certify their rendering
    assert set(table.controller) == set(CONTROLLERS)
    for controller, rows in table.groupby("controller"):
        assert confusion(rows)["stable_broke"] == 0, rows[rows.false_stable]
        assert (rows.segment_loop_verdict == rows.loop_verdict).all(), controller
        if controller != "proposed":
            assert (rows.loop_verdict == "unstable").all()
            assert rows.loop_verdict_reason.str.contains(RENDERING_NOT_COVERED, regex=False).all()
    assert not table.false_stable.any()
    if not scheduled:
        assert c["unstable_broke"] > 0


def test_the_exponentials_run_on_one_blas_thread(monkeypatch):
    from threadpoolctl import threadpool_info

    from sbw_eval.stack import rack_loop

    seen: list[int] = []
    real = rack_loop.expm

    def spy(a):
        seen.extend(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
        return real(a)

    monkeypatch.setattr(rack_loop, "expm", spy)
    rack_loop._analyze_rack_loop.cache_clear()
    analyze_rack_loop(design(2), 31.0 / 3.6)
    assert seen and set(seen) == {1}
