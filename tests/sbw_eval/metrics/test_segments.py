"""Per-segment scoring on synthetic histories with known answers."""

import dataclasses
import math
import tracemalloc

import numpy as np
import pandas as pd
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.history import EpisodeHistory
from sbw_eval.metrics.feel import STANDARD_GRAVITY_MPS2
from sbw_eval.metrics.segments import (
    SEGMENT_COLUMNS,
    cut_segments,
    score_episode,
    score_segments,
)
from sbw_eval.spool import SampleSpool
from sbw_eval.stack import kernel as K
from sbw_eval.stack.faults import Faults, SensorFault
from sbw_eval.stack.rack_loop import RENDERING_NOT_COVERED, RackLoopDesign
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.stack.truth import DEFAULT_SIGN_DEADBAND_RAD_S, deadband_sign

DT = 1e-3
SPS = 20  # samples per decision
DEG = math.pi / 180.0
META = {"run_id": "r1", "scenario": "sc", "env": "road", "controller": "proposed",
        "driver": "weave", "seed": 7}  # fmt: skip


def make_history(
    samples: np.ndarray,
    segments: list[tuple[str, float]],
    *,
    truth: np.ndarray | None = None,
    meta: dict | None = None,
    inertia_kgm2: float = 0.0019,
    mu: float = 0.85,
    lateral_offset_m: np.ndarray | None = None,
    extra: dict | None = None,
) -> EpisodeHistory:
    """A history whose decisions belong to ``segments`` = [(id, duration_s), ...]."""
    n_steps = samples.shape[0] // SPS
    ids = np.array([sid for sid, d in segments for _ in range(round(d / (SPS * DT)))], dtype=str)
    assert ids.size == n_steps
    steps = pd.DataFrame(
        {
            "time_s": (np.arange(n_steps) + 1) * SPS * DT,
            "s_m": np.arange(n_steps) * 0.4,
            "lateral_offset_m": (
                np.zeros(n_steps) if lateral_offset_m is None else lateral_offset_m
            ),
            "mu": mu,
            "segment_id": ids,
            "surface": [f"surf-{i}" for i in ids],
            "true_stiffness_ratio": np.full(n_steps, np.nan) if truth is None else truth,
            "speed_mps": 20.0,
        }
    )
    return EpisodeHistory(
        meta={**META, **(meta or {})}, samples=samples, steps=steps,
        samples_per_step=SPS, sample_time_s=DT, hand_wheel_inertia_kgm2=inertia_kgm2,
        extra=extra or {},
    )  # fmt: skip


def zeros(duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    n = round(duration_s / DT)
    s = np.zeros((n, K.N_OUT))
    s[:, K.O_SPEED] = 20.0
    return s, np.arange(n) * DT


def weave(s: np.ndarray, t: np.ndarray, amp_deg: float, freq_hz: float) -> None:
    w = 2 * math.pi * freq_hz
    s[:, K.O_THETA] = amp_deg * DEG * np.sin(w * t)
    s[:, K.O_OMEGA] = amp_deg * DEG * w * np.cos(w * t)


# --- cutting --------------------------------------------------------------------------


def test_cut_segments_recurring_id_is_a_new_segment():
    s, _ = zeros(5 * SPS * DT)
    h = make_history(s, [("a", 0.04), ("b", 0.04), ("a", 0.02)])
    assert cut_segments(h) == [("a", 0, 2), ("b", 2, 4), ("a", 4, 5)]
    df = score_segments(h)
    assert list(df["segment_index"]) == [0, 1, 2]
    assert list(df["segment_id"]) == ["a", "b", "a"]
    assert df["start_s"].to_numpy() == pytest.approx([0.0, 0.04, 0.08])
    assert df["end_s"].to_numpy() == pytest.approx([0.04, 0.08, 0.10])
    assert df["duration_s"].to_numpy() == pytest.approx([0.04, 0.04, 0.02])


def test_columns_dtypes_and_ids():
    s, _ = zeros(2.0)
    s[:1000, K.O_SPEED] = 10.0
    df = score_segments(make_history(s, [("a", 2.0)], mu=0.3))
    assert tuple(df.columns) == SEGMENT_COLUMNS
    row = df.iloc[0]
    assert (row["run_id"], row["env"], row["controller"], row["seed"]) == (
        "r1",
        "road",
        "proposed",
        7,
    )
    assert (row["surface"], row["mu"]) == ("surf-a", 0.3)
    assert (row["speed_min_kph"], row["speed_max_kph"]) == pytest.approx((36.0, 72.0))
    assert df["converged"].dtype == bool and df["limit_cycle"].dtype == bool
    assert df["segment_index"].dtype == np.int64
    assert df["torque_gradient_nm_per_deg"].dtype == np.float64
    assert df["generated_energy_j"].dtype == np.float64


# --- the whole-loop verdict (R.9) ---------------------------------------------------------

LOOP = ["loop_verdict", "loop_verdict_reason", "min_rack_loop_margin"]


def loop_of(**kwargs) -> pd.Series:
    s, _ = zeros(1.0)
    return score_segments(make_history(s, [("a", 1.0)], **kwargs)).iloc[0][LOOP]


def test_proposed_at_the_default_configuration_is_stable_with_no_reason():
    row = loop_of()
    assert row.loop_verdict == "stable" and row.loop_verdict_reason == ""
    assert row.min_rack_loop_margin > 0.0  # 72 km/h, the nominal 1 kHz rack sensor


@pytest.mark.parametrize("controller", ["rack-force", "position-error"])
def test_a_baseline_segment_is_flagged_for_its_rendering_with_its_margin(controller):
    design = RackLoopDesign.from_config(SbwConfig(controller=controller))
    row = loop_of(meta={"controller": controller}, extra={"rack_loop": design})
    assert row.loop_verdict == "unstable"
    assert row.loop_verdict_reason == RENDERING_NOT_COVERED
    # the rack loop's own margin, unchanged: the same design certified gives the same number
    certified = dataclasses.replace(design, rendering_certified=True)
    same = loop_of(meta={"controller": controller}, extra={"rack_loop": certified})
    assert same.loop_verdict == "stable" and same.loop_verdict_reason == ""
    assert row.min_rack_loop_margin == same.min_rack_loop_margin > 0.0
    # without a design the history's built-in controller is judged alike
    assert loop_of(meta={"controller": controller}).equals(row)


def test_an_unknown_controller_without_a_design_is_flagged_not_imported():
    row = loop_of(meta={"controller": "no_such_package.module:Controller"})
    assert row.loop_verdict == "unstable" and row.loop_verdict_reason == RENDERING_NOT_COVERED
    assert row.min_rack_loop_margin == loop_of().min_rack_loop_margin


def test_a_plugin_without_the_flag_is_flagged():
    name = "tests.sbw_eval.stack.plugin_fixture:RACK_FORCE_CLONE"
    design = RackLoopDesign.from_config(SbwConfig(controller=name))
    row = loop_of(meta={"controller": name}, extra={"rack_loop": design})
    assert row.loop_verdict == "unstable" and row.loop_verdict_reason == RENDERING_NOT_COVERED


def test_an_unstable_rack_loop_gives_its_margin_as_the_reason():
    cfg = SbwConfig(faults=Faults(rack_sensor=SensorFault(period_samples=4)))
    row = loop_of(extra={"rack_loop": RackLoopDesign.from_config(cfg)})
    assert row.loop_verdict == "unstable" and row.min_rack_loop_margin < 0.0
    assert row.loop_verdict_reason == f"rack loop margin {row.min_rack_loop_margin:.1f} 1/s"
    flagged = RackLoopDesign.from_config(dataclasses.replace(cfg, controller="rack-force"))
    both = loop_of(extra={"rack_loop": flagged})
    assert both.loop_verdict_reason == f"{row.loop_verdict_reason}; {RENDERING_NOT_COVERED}"


def test_unseeded_run_has_missing_seed():
    s, _ = zeros(0.1)
    df = score_segments(make_history(s, [("a", 0.1)], meta={"seed": None}))
    assert df["seed"].dtype == "Int64" and df["seed"].isna().all()


def test_empty_history_gives_empty_frame():
    h = make_history(np.zeros((0, K.N_OUT)), [])
    df = score_segments(h)
    assert len(df) == 0 and tuple(df.columns) == SEGMENT_COLUMNS
    assert score_episode(h)["n_segments"] == 0


def test_missing_meta_key_is_named():
    s, _ = zeros(0.1)
    h = make_history(s, [("a", 0.1)])
    del h.meta["controller"]
    with pytest.raises(ParameterError, match="controller"):
        score_segments(h)


# --- feel -------------------------------------------------------------------------------

KG = 0.1  # N·m/deg
A_DEG = 5.0
FREQ = 0.25  # Hz: three cycles in 12 s


def test_linear_spring_weave():
    s, t = zeros(12.0)
    weave(s, t, A_DEG, FREQ)
    s[:, K.O_TSW] = KG * np.rad2deg(s[:, K.O_THETA])
    row = score_segments(make_history(s, [("a", 12.0)])).iloc[0]
    assert row["torque_gradient_nm_per_deg"] == pytest.approx(KG, rel=1e-4)
    assert row["torque_at_zero_deg_nm"] == pytest.approx(0.0, abs=1e-4)
    assert row["hysteresis_area_nm_deg"] == pytest.approx(0.0, abs=1e-3)
    assert row["hysteresis_width_deg"] == pytest.approx(0.0, abs=1e-3)
    assert row["hysteresis_torque_width_nm"] == pytest.approx(0.0, abs=1e-4)
    # nothing in the 5–50 Hz band (but band_rms's short edge padding leaves ~2e-4 N·m)
    assert row["hf_torque_rms_nm"] == pytest.approx(0.0, abs=1e-3)
    assert np.isnan(row["transition_torque_at_5deg_nm"])
    assert np.isnan(row["return_overshoot_deg"])
    assert not row["limit_cycle"]


def test_friction_weave_hysteresis():
    c = 0.2  # N·m
    s, t = zeros(12.0)
    weave(s, t, A_DEG, FREQ)
    s[:, K.O_TSW] = KG * np.rad2deg(s[:, K.O_THETA]) + c * np.sign(s[:, K.O_OMEGA])
    row = score_segments(make_history(s, [("a", 12.0)])).iloc[0]
    # the low-pass rounds the friction step at the turning points only
    assert row["torque_at_zero_deg_nm"] == pytest.approx(c, rel=1e-3)
    assert row["hysteresis_torque_width_nm"] == pytest.approx(2 * c, rel=1e-3)
    assert row["hysteresis_width_deg"] == pytest.approx(2 * c / KG, rel=1e-3)
    assert row["hysteresis_area_nm_deg"] == pytest.approx(4 * c * A_DEG, rel=1e-3)
    assert row["torque_gradient_nm_per_deg"] == pytest.approx(KG, rel=1e-3)


def test_steering_sensitivity():
    sens = 0.8  # g/100 deg
    s, t = zeros(6.0)
    weave(s, t, A_DEG, FREQ)
    s[:, K.O_AY_] = sens / 100.0 * STANDARD_GRAVITY_MPS2 * np.rad2deg(s[:, K.O_THETA])
    row = score_segments(make_history(s, [("a", 6.0)])).iloc[0]
    assert row["steering_sensitivity_g_per_100deg"] == pytest.approx(sens, rel=1e-9)


def test_hf_torque_rms_of_a_20hz_sine():
    amp = 0.3
    s, t = zeros(5.0)
    s[:, K.O_TSW] = amp * np.sin(2 * math.pi * 20.0 * t)
    row = score_segments(make_history(s, [("a", 5.0)])).iloc[0]
    assert row["hf_torque_rms_nm"] == pytest.approx(amp / math.sqrt(2), rel=1e-2)


def test_quiet_and_short_segments_are_nan_without_raising():
    s, _ = zeros(2.02)
    df = score_segments(make_history(s, [("quiet", 2.0), ("short", 0.02)]))
    feel_cols = ["torque_at_zero_deg_nm", "torque_gradient_nm_per_deg", "hysteresis_area_nm_deg",
                 "hysteresis_width_deg", "hysteresis_torque_width_nm",
                 "steering_sensitivity_g_per_100deg", "return_overshoot_deg",
                 "convergence_time_s", "est_rmse", "est_bias", "est_final_error"]  # fmt: skip
    assert df[feel_cols].isna().all().all()
    assert df["hf_torque_rms_nm"].iloc[0] == 0.0  # a quiet wheel has no HF content
    assert np.isnan(df["hf_torque_rms_nm"].iloc[1])  # 20 ms: shorter than one 5 Hz period
    assert not df["converged"].any() and not df["limit_cycle"].any()
    assert (df["generated_energy_j"] == 0.0).all()  # no motion, no work


def test_small_wiggle_is_not_a_weave():
    s, t = zeros(4.0)
    weave(s, t, 0.5, FREQ)  # crosses zero, but stays within ±1 deg
    s[:, K.O_TSW] = KG * np.rad2deg(s[:, K.O_THETA])
    row = score_segments(make_history(s, [("a", 4.0)])).iloc[0]
    assert np.isnan(row["torque_gradient_nm_per_deg"])


RATE_DPS = 5.0
FINAL_DEG = 20.0
DEADBAND_DEG = 2.0


def ramp_history(ramp: bool) -> EpisodeHistory:
    """1 s at 0, a 5 deg/s ramp to 20 deg, 2 s hold; T = k·max(0, θ − d)."""
    s, t = zeros(7.0)
    ang = np.clip(RATE_DPS * (t - 1.0), 0.0, FINAL_DEG)
    s[:, K.O_THETA] = ang * DEG
    s[:, K.O_OMEGA] = np.where((t > 1.0) & (ang < FINAL_DEG), RATE_DPS * DEG, 0.0)
    s[:, K.O_TSW] = KG * np.maximum(0.0, ang - DEADBAND_DEG)
    return make_history(s, [("a", 7.0)], meta={"ramp": ramp, "driver": "transition"})


def test_transition_ramp():
    row = score_segments(ramp_history(True)).iloc[0]
    assert row["transition_torque_at_5deg_nm"] == pytest.approx(KG * (5 - DEADBAND_DEG), rel=1e-3)
    assert row["transition_torque_at_10deg_nm"] == pytest.approx(KG * (10 - DEADBAND_DEG), rel=1e-3)
    assert row["transition_gradient_5_10_nm_per_deg"] == pytest.approx(KG, rel=1e-3)
    expected_deadband = DEADBAND_DEG + 0.1 * (FINAL_DEG - DEADBAND_DEG)
    assert row["transition_torque_deadband_deg"] == pytest.approx(expected_deadband, abs=0.05)


def test_transition_needs_a_ramp_driver():
    row = score_segments(ramp_history(False)).iloc[0]
    assert np.isnan(row["transition_torque_at_5deg_nm"])


# --- return test, limit cycle, hands-off energy ------------------------------------------

THETA0_DEG = 10.0
SIGMA = 2.0  # 1/s
OMEGA_D = 2 * math.pi * 1.5  # rad/s
RELEASE_S = 2.0


def release_history(sigma: float = SIGMA, amp_deg: float = THETA0_DEG, w: float = OMEGA_D,
                    hold_deg: float | None = None, segments=None, duration_s: float = 8.0,
                    meta: dict | None = None) -> EpisodeHistory:  # fmt: skip
    """Held at θ0 until 2 s, then θ = θ0·e^(−στ)·cos(wτ); motor T_m = Kθ + Bω (J θ̈ = −T_m)."""
    j = 0.0019
    s, t = zeros(duration_s)
    tau = np.maximum(t - RELEASE_S, 0.0)
    a = amp_deg * DEG
    env = a * np.exp(-sigma * tau)
    theta = env * np.cos(w * tau)
    omega = np.where(t >= RELEASE_S, -env * (sigma * np.cos(w * tau) + w * np.sin(w * tau)), 0.0)
    if hold_deg is not None:
        theta = np.where(t >= RELEASE_S, theta, hold_deg * DEG)
    k_m, b_m = j * (sigma**2 + w**2), 2 * j * sigma
    s[:, K.O_THETA], s[:, K.O_OMEGA] = theta, omega
    s[:, K.O_TMOT] = k_m * theta + b_m * omega
    s[:, K.O_TSW] = np.where(t < RELEASE_S, s[:, K.O_TMOT], 0.0)
    return make_history(
        s, segments or [("a", 4.0), ("b", duration_s - 4.0)], inertia_kgm2=j,
        meta={"release_s": RELEASE_S, "driver": "hands-off", **(meta or {})},
    )  # fmt: skip


def test_return_overshoot_and_remaining_angle():
    df = score_segments(release_history(segments=[("a", 7.0), ("b", 1.0)]))
    # the first swing past the centre peaks where tan(wτ) = −σ/w
    tau_peak = (math.pi - math.atan(SIGMA / OMEGA_D)) / OMEGA_D
    overshoot = -THETA0_DEG * math.exp(-SIGMA * tau_peak) * math.cos(OMEGA_D * tau_peak)
    remaining = abs(THETA0_DEG * math.exp(-SIGMA * 4.0) * math.cos(OMEGA_D * 4.0))
    assert df["return_overshoot_deg"].iloc[0] == pytest.approx(overshoot, rel=1e-4)
    assert df["return_remaining_deg"].iloc[0] == pytest.approx(remaining, rel=1e-3)
    assert np.isnan(df["return_overshoot_deg"].iloc[1])  # the release is not in it
    # a passive (K, B) rendering generates nothing, held or released
    assert (df["generated_energy_j"] == 0.0).all()
    assert not df["limit_cycle"].any()  # decays, and at 1.5 Hz


def test_return_window_runs_across_segment_ends():
    # release at 2 s in segment "a" (0–4 s): the 4 s window ends in segment "b"
    df = score_segments(release_history())
    remaining = abs(THETA0_DEG * math.exp(-SIGMA * 4.0) * math.cos(OMEGA_D * 4.0))
    assert df["return_remaining_deg"].iloc[0] == pytest.approx(remaining, rel=1e-3)
    assert df["return_window_complete"].iloc[0] is True or df["return_window_complete"].iloc[0]
    assert pd.isna(df["return_window_complete"].iloc[1])  # no release in it
    assert df["return_window_complete"].dtype == "boolean"
    # feel torque metrics use the driven part only: the second segment has none
    assert np.isnan(df["hf_torque_rms_nm"].iloc[1])


def test_cut_return_window_is_flagged():
    # the episode ends 3 s after the release: the window is cut short
    df = score_segments(release_history(duration_s=5.0, segments=[("a", 4.0), ("b", 1.0)]))
    tau = 3.0 - DT
    remaining = abs(THETA0_DEG * math.exp(-SIGMA * tau) * math.cos(OMEGA_D * tau))
    assert df["return_remaining_deg"].iloc[0] == pytest.approx(remaining, rel=1e-3)
    assert not df["return_window_complete"].iloc[0]


def test_no_release_has_no_return_flag():
    s, _ = zeros(1.0)
    df = score_segments(make_history(s, [("a", 1.0)]))
    assert df["return_window_complete"].isna().all()


def test_growing_oscillation_generates_energy():
    df = score_segments(release_history(sigma=-0.3))
    h0 = 0.5 * 0.0019 * (0.3**2 + OMEGA_D**2) * (THETA0_DEG * DEG) ** 2
    assert df["generated_energy_j"].iloc[1] > 0.1 * h0


W_LC = 2 * math.pi * 5.0


@pytest.mark.parametrize(
    ("sigma", "amp_deg", "expected"),
    [(0.0, 0.3, True), (0.0, 3.0, False), (3.0, 0.3, False), (0.0, 0.0, False)],
    ids=["small-sustained", "large", "decaying", "at-rest"],
)
def test_limit_cycle_after_release(sigma, amp_deg, expected):
    h = release_history(sigma=sigma, amp_deg=amp_deg, w=W_LC, hold_deg=0.0)
    assert list(score_segments(h)["limit_cycle"]) == [expected, expected]


def test_limit_cycle_needs_a_two_second_tail():
    h = release_history(sigma=0.0, amp_deg=0.3, w=W_LC, hold_deg=0.0,
                        segments=[("a", 3.5), ("b", 4.5)])  # fmt: skip
    assert list(score_segments(h)["limit_cycle"]) == [False, True]  # 1.5 s, then 4.5 s


def test_driven_oscillation_is_no_limit_cycle():
    h = release_history(sigma=0.0, amp_deg=0.3, w=W_LC, meta={"release_s": None})
    assert not score_segments(h)["limit_cycle"].any()


# --- driven energy ------------------------------------------------------------------------

K_NM_PER_RAD = 5.0
B_NMS = 0.05


def spring_damper_run(b_nms: float, duration_s: float = 6.0) -> np.ndarray:
    """J θ̈ = T_sw − T_m, T_m = kθ + bω held per sample, driver T_sw = sin(2π·0.5 t)."""
    j, sub = 0.0019, 20
    s, t = zeros(duration_s)
    h = DT / sub
    theta = omega = 0.0
    for i, ti in enumerate(t):
        t_m = K_NM_PER_RAD * theta + b_nms * omega
        s[i, K.O_THETA], s[i, K.O_OMEGA], s[i, K.O_TMOT] = theta, omega, t_m
        t_sw = 0.0
        for m in range(sub):
            drv = math.sin(math.pi * (ti + m * h))
            t_sw += drv / sub
            omega += h * (drv - t_m) / j
            theta += h * omega
        s[i, K.O_TSW] = t_sw
    return s


def test_passive_spring_damper_generates_no_energy():
    s = spring_damper_run(B_NMS)
    df = score_segments(make_history(s, [("a", 3.0), ("b", 3.0)]))
    assert (df["generated_energy_j"] == 0.0).all()
    # and the driver's feel of it: T_sw ≈ kθ (quasi-static), ≈ 5/57.3 N·m/deg
    assert df["torque_gradient_nm_per_deg"].iloc[1] == pytest.approx(K_NM_PER_RAD * DEG, rel=2e-2)


def test_negative_damping_generates_energy():
    """Prescribed θ = A sin(wt) with T_m = kθ − bω held per sample.

    Per sample the motor's work beyond the spring storage is b·ω_h·Δθ_h + ½·k·Δθ_h²,
    so over whole cycles it generates (b + k·T/2)·A²w²·t/2.
    """
    a, w, dur = 0.2, 2 * math.pi * 0.5, 4.0
    s, t = zeros(dur)
    s[:, K.O_THETA] = a * np.sin(w * t)
    s[:, K.O_OMEGA] = a * w * np.cos(w * t)
    s[:, K.O_TMOT] = K_NM_PER_RAD * s[:, K.O_THETA] - B_NMS * s[:, K.O_OMEGA]
    row = score_segments(make_history(s, [("a", dur)])).iloc[0]
    expected = (B_NMS + K_NM_PER_RAD * DT / 2) * a**2 * w**2 * dur / 2
    assert row["generated_energy_j"] == pytest.approx(expected, rel=1e-2)


# --- estimator ----------------------------------------------------------------------------

KBAR = 50.0  # N·m/rad
RACK_AMP_RAD = 0.1
RACK_HZ = 0.5


def rack_weave(s: np.ndarray, t: np.ndarray, ratio: np.ndarray, amp_rad: float = RACK_AMP_RAD,
               b_nms: float = 0.3, f_nm: float = 1.0) -> None:  # fmt: skip
    """A rack weaving under the load ``Δ K̄ θ + b ω + F sgn ω`` (the estimator's model)."""
    w = 2 * math.pi * RACK_HZ
    s[:, K.O_RK] = amp_rad * np.sin(w * t)
    s[:, K.O_RK_OMEGA] = amp_rad * w * np.cos(w * t)
    s[:, K.O_KBAR] = KBAR
    sgn = deadband_sign(s[:, K.O_RK_OMEGA], DEFAULT_SIGN_DEADBAND_RAD_S)
    s[:, K.O_RK_LOAD] = ratio * KBAR * s[:, K.O_RK] + b_nms * s[:, K.O_RK_OMEGA] + f_nm * sgn
    s[:, K.O_RK_DYN] = s[:, K.O_RK]  # the truth's column (a static rack: the steer itself)


def estimator_history(est_of_t, ratios=(1.0, 0.5), seg_s: float = 10.0,
                      amp_rad: float = RACK_AMP_RAD) -> EpisodeHistory:  # fmt: skip
    """Two segments of a rack weave with true ratios ``ratios``.

    The estimate is a function of the time since each segment start; the
    windowed truth of the steps is left unknown.
    """
    s, t = zeros(2 * seg_s)
    ratio = np.where(t < seg_s, ratios[0], ratios[1])
    rack_weave(s, t, ratio, amp_rad)
    tau = np.mod(t + DT, seg_s)  # time at the end of each sample since the segment start
    tau[tau < DT / 2] = seg_s
    s[:, K.O_EST_K] = est_of_t(tau, ratio)
    return make_history(s, [("a", seg_s), ("b", seg_s)])


def test_settled_truth_is_the_segment_fit():
    df = score_segments(estimator_history(lambda tau, r: r))
    assert df["identifiable"].all()
    assert df["settled_true_stiffness_ratio"].to_numpy() == pytest.approx([1.0, 0.5], rel=1e-9)
    assert df["excitation_rad"].to_numpy() == pytest.approx(
        [RACK_AMP_RAD / math.sqrt(2)] * 2, rel=1e-3
    )
    for col in ("est_bias", "est_rmse", "est_final_error", "estimate_error"):
        assert df[col].to_numpy() == pytest.approx([0.0, 0.0], abs=1e-9)
    assert df["final_estimated_stiffness_ratio"].to_numpy() == pytest.approx([1.0, 0.5])
    # right from the first decision: no window to wait for
    assert df["convergence_time_s"].to_numpy() == pytest.approx([SPS * DT] * 2)


def test_exponential_convergence_time():
    tau_s = 1.0
    df = score_segments(estimator_history(lambda tau, r: r * (1 + np.exp(-tau / tau_s))))
    assert df["converged"].all()
    # band 10 % of 1.0 and of 0.5 (both above 0.02): τ·ln 10 in both segments
    assert df["convergence_time_s"].to_numpy() == pytest.approx(
        [tau_s * math.log(10.0)] * 2, abs=1e-3
    )


def test_convergence_times_are_not_the_window():
    times = []
    for tau_s in (0.2, 0.5, 0.9):
        df = score_segments(estimator_history(lambda tau, r, c=tau_s: r * (1 + np.exp(-tau / c))))
        times.append(float(df["convergence_time_s"].iloc[1]))
    assert times == pytest.approx([c * math.log(10.0) for c in (0.2, 0.5, 0.9)], abs=2e-3)
    assert len(set(times)) == 3 and min(times) < 3.3


def test_absolute_band_near_zero_truth():
    # ice-like truth 0.03: an error of 0.015 is inside the 0.02 floor of the band
    df = score_segments(estimator_history(lambda tau, r: r + 0.015, ratios=(0.03, 0.03)))
    assert df["converged"].all()
    assert df["estimate_error"].to_numpy() == pytest.approx([0.5, 0.5], rel=1e-6)
    df = score_segments(estimator_history(lambda tau, r: r + 0.025, ratios=(0.03, 0.03)))
    assert not df["converged"].any()
    # a truth within the band of zero has no relative error, only the absolute one
    df = score_segments(estimator_history(lambda tau, r: r + 0.01, ratios=(0.01, 0.01)))
    assert df["estimate_error"].isna().all()
    assert df["est_final_error"].to_numpy() == pytest.approx([0.01, 0.01])


def test_estimate_never_within_band():
    row = score_segments(estimator_history(lambda tau, r: 2.0 + 0 * tau)).iloc[1]
    assert not row["converged"] and np.isnan(row["convergence_time_s"])
    assert (row["est_bias"], row["est_rmse"], row["est_final_error"]) == pytest.approx(
        (1.5, 1.5, 1.5)
    )
    assert row["estimate_error"] == pytest.approx(3.0)


def test_unexcited_segment_is_not_identifiable():
    # the rack moves 0.005 rad (below 0.01 rad RMS): no score, and no estimate reported
    df = score_segments(estimator_history(lambda tau, r: -0.113 + 0 * tau, amp_rad=0.005))
    assert not df["identifiable"].any() and not df["converged"].any()
    cols = ["convergence_time_s", "est_rmse", "est_bias", "estimate_error",
            "final_estimated_stiffness_ratio", "settled_true_stiffness_ratio"]  # fmt: skip
    assert df[cols].isna().all().all()
    assert df["excitation_rad"].to_numpy() == pytest.approx([0.005 / math.sqrt(2)] * 2, rel=1e-3)


def test_rack_at_rest_is_not_identifiable():
    s, _ = zeros(4.0)
    s[:, K.O_KBAR] = KBAR
    s[:, K.O_EST_K] = 0.7
    df = score_segments(make_history(s, [("a", 4.0)]))
    assert not df["identifiable"].iloc[0] and df["excitation_rad"].iloc[0] == 0.0


def test_short_segment_is_not_identifiable():
    df = score_segments(estimator_history(lambda tau, r: r, seg_s=0.5))
    assert not df["identifiable"].any()


def test_final_update_state_and_margins():
    s, _ = zeros(2.0)
    s[:, K.O_RHO_D], s[:, K.O_RHO_F], s[:, K.O_RHO_K] = 0.9, 0.8, 0.7
    s[:, K.O_GAMMA] = np.linspace(0.9, 0.95, s.shape[0])
    s[:, K.O_M33A] = 1.0
    s[1500, K.O_M33A] = -0.25
    s[:, K.O_M35] = np.linspace(2.0, 0.5, s.shape[0])
    offset = np.zeros(100)
    offset[70] = -1.5
    df = score_segments(h := make_history(s, [("a", 1.0), ("b", 1.0)], lateral_offset_m=offset))
    last = df.iloc[1]
    assert (last["final_rho_d"], last["final_rho_f"], last["final_rho_k"]) == (0.9, 0.8, 0.7)
    assert last["final_gamma"] == pytest.approx(0.95)
    assert df["min_margin_5_33a"].to_numpy() == pytest.approx([1.0, -0.25])
    assert df["min_margin_5_35"].iloc[1] == pytest.approx(0.5)
    run = score_episode(h, df)
    assert run["n_segments"] == 2 and run["duration_s"] == pytest.approx(2.0)
    assert run["min_margin_5_33a"] == pytest.approx(-0.25)
    assert run["min_margin_5_35"] == pytest.approx(0.5)
    assert run["max_abs_lateral_offset_m"] == pytest.approx(1.5)
    assert run["generated_energy_j"] == 0.0 and run["run_id"] == "r1"


# --- speed --------------------------------------------------------------------------------


def test_sixty_second_episode_of_ten_segments():
    s, t = zeros(60.0)
    weave(s, t, 20.0, 0.3)
    s[:, K.O_TSW] = KG * np.rad2deg(s[:, K.O_THETA]) + 0.2 * np.sign(s[:, K.O_OMEGA])
    s[:, K.O_TMOT] = 0.9 * s[:, K.O_TSW]
    s[:, K.O_EST_K] = 1.0
    rack_weave(s, t, np.ones(t.size))
    h = make_history(s, [(f"seg{i % 4}", 6.0) for i in range(10)], truth=np.ones(3000))
    df = score_segments(h)
    assert len(df) == 10 and df["converged"].all()


# --- a history streamed to disk -------------------------------------------------------


def spooled(h: EpisodeHistory, block_rows: int = 977) -> EpisodeHistory:
    """The same history with its samples in a :class:`SampleSpool` (blocks not aligned)."""
    sp = SampleSpool(K.N_OUT, block_rows=block_rows)
    for a in range(0, h.samples.shape[0], SPS):
        sp.append(h.samples[a : a + SPS])
    return dataclasses.replace(h, samples=sp)


def _weave_run(duration_s: float = 12.0) -> EpisodeHistory:
    s, t = zeros(duration_s)
    weave(s, t, 20.0, 0.3)
    s[:, K.O_TSW] = KG * np.rad2deg(s[:, K.O_THETA]) + 0.2 * np.sign(s[:, K.O_OMEGA])
    s[:, K.O_TMOT] = 0.9 * s[:, K.O_TSW] + 0.01 * np.sin(2 * math.pi * 20 * t)
    s[:, K.O_EST_K] = 1.0
    s[:, K.O_AY_] = 0.05 * s[:, K.O_THETA]
    s[:, K.O_MU] = 0.85
    rack_weave(s, t, np.ones(t.size))
    n_steps = t.size // SPS
    return make_history(s, [("a", duration_s / 2), ("b", duration_s / 2)], truth=np.ones(n_steps))


@pytest.mark.parametrize(
    "make",
    [_weave_run, lambda: release_history(segments=[("a", 7.0), ("b", 1.0)]),
     lambda: ramp_history(True), lambda: estimator_history(lambda tau, r: r * (1 + np.exp(-tau)))],
    ids=["weave", "release", "ramp", "estimator"],
)  # fmt: skip
def test_a_spooled_history_scores_bit_for_bit_like_the_array(make):
    h = make()
    here, there = score_segments(h), score_segments(spooled(h))
    pd.testing.assert_frame_equal(here, there, check_exact=True)
    assert score_episode(h, here) == score_episode(spooled(h), there)


def _scoring_peak_mb(h: EpisodeHistory) -> float:
    score_segments(h)  # warm up (compilation, filter design)
    tracemalloc.start()
    try:
        score_segments(h)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_scoring_a_spooled_history_holds_a_few_columns():
    short, long = _weave_run(40.0), _weave_run(80.0)  # two segments each: 20 s, then 40 s
    grown_column_mb = (long.samples.shape[0] - short.samples.shape[0]) / 2 * 8 / 1e6
    growth = _scoring_peak_mb(spooled(long)) - _scoring_peak_mb(spooled(short))
    # a few copies of one segment's column; the 17-point storage grid alone held 34
    assert growth < 8.0 * grown_column_mb


def _storage_by_numpy(base, q, k_high, points=17, levels=7):
    """The storage search as NumPy calls made it (the reference of the compiled one)."""
    from sbw_eval.stack.energy import shifted_rises

    lo, hi, best = 0.0, k_high, 0.0
    for _ in range(levels):
        ks = np.linspace(lo, hi, points)
        i = int(np.argmin(shifted_rises(base, q, ks)))
        best = float(ks[i])
        lo, hi = float(ks[max(i - 1, 0)]), float(ks[min(i + 1, ks.size - 1)])
        if hi <= lo:
            break
    return best


@pytest.mark.parametrize("case", range(60))
def test_the_compiled_storage_search_is_numpy_s_nested_grid_bit_for_bit(case):
    from sbw_eval.metrics.segments import _min_quadratic_storage

    rng = np.random.default_rng(case)
    n = int(rng.integers(2, 3000))
    theta = np.cumsum(rng.standard_normal(n)) * rng.choice([1e-6, 1e-3, 0.05])
    motor = rng.standard_normal(n) * rng.choice([0.0, 1e-3, 2.0]) - rng.uniform(0, 30) * theta
    work = np.concatenate(([0.0], np.cumsum(-motor[:-1] * np.diff(theta))))
    q = 0.5 * theta * theta
    amp = float(np.max(np.abs(theta)))
    bounds = [4.0 * float(np.max(np.abs(motor))) / amp, 0.0, rng.uniform(0, 1e-300)]
    if case % 10 == 0:
        bounds += [math.inf, math.nan, 1e308]
    for k_high in bounds:
        with np.errstate(invalid="ignore"):  # an infinite bound: NaN in the grid, as compiled
            want = _storage_by_numpy(work, q, k_high)
        got = _min_quadratic_storage(work, q, k_high)
        assert np.float64(got).tobytes() == np.float64(want).tobytes(), k_high


@pytest.mark.slow
def test_the_storage_search_interpreted_gives_the_same_stiffness():
    """With ``NUMBA_DISABLE_JIT=1`` the search runs as Python: the same bits as compiled."""
    import os
    import subprocess
    import sys

    script = (
        "import numpy as np\n"
        "from sbw_eval.metrics.segments import _min_quadratic_storage\n"
        "rng = np.random.default_rng(3)\n"
        "theta = np.cumsum(rng.standard_normal(900)) * 1e-3\n"
        "q = 0.5 * theta * theta\n"
        "work = np.concatenate(([0.0], np.cumsum(-(25.0 * theta[:-1]) * np.diff(theta))))\n"
        "print(np.float64(_min_quadratic_storage(work, q, 100.0)).tobytes().hex())\n"
    )
    out = {}
    for flag in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        cmd = [sys.executable, "-c", script]
        run = subprocess.run(cmd, check=True, env=env, capture_output=True)
        out[flag] = run.stdout
    assert out["0"] == out["1"] and out["0"].strip()
