import os
import subprocess
import sys

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.rack import (
    RackParams,
    SmcParams,
    rack_substep,
    simulate_spring_tracking,
    smc_step,
)

K_TRUE = 60.0


def sine_reference(duration_s, t_s=1e-3, amp=0.5, freq=0.3):
    t = np.arange(1, round(duration_s / t_s) + 1) * t_s
    w = 2.0 * np.pi * freq
    return t, amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t)


def track(rack=None, smc=None, stiffness=K_TRUE, duration_s=8.0, k_hat0=0.0):
    rack = rack or RackParams()
    smc = smc or SmcParams()
    t, r, rd, rdd = sine_reference(duration_s, rack.sample_time_s)
    sensor = np.array([rack.resolution_rad, rack.sample_time_s, rack.iir_gamma])
    hist = simulate_spring_tracking(
        r, rd, rdd, stiffness, rack.as_array(), sensor, smc.as_array(),
        rack.torque_limit_nm, rack.substeps, k_hat0, 0.0,
    )  # fmt: skip
    return t, r, hist


def test_tracks_sinusoid_against_unknown_spring_and_learns_its_stiffness():
    t, r, hist = track()
    late = t > 2.0
    rms = np.sqrt(np.mean((hist[late, 0] - r[late]) ** 2))
    assert rms < 0.01
    assert abs(hist[-1, 4] - K_TRUE) < 0.2 * K_TRUE
    assert np.all(np.abs(hist[t > 4.0, 4] - K_TRUE) < 0.2 * K_TRUE)


@pytest.mark.parametrize("stiffness", [0.0, 20.0, 120.0])
def test_quantized_closed_loop_is_bounded_and_torque_within_limit(stiffness):
    rack = RackParams()
    _, _, hist = track(rack=rack, stiffness=stiffness, duration_s=10.0)
    assert np.isfinite(hist).all()
    assert np.all(np.abs(hist[:, 3]) <= rack.torque_limit_nm)
    assert np.all(np.abs(hist[:, 0]) < 1.0)
    smc = SmcParams()
    assert np.all((hist[:, 4] >= 0.0) & (hist[:, 4] <= smc.stiffness_max_nm_per_rad))


def test_sensed_angle_is_on_the_quantization_grid():
    rack = RackParams()
    _, _, hist = track(rack=rack, duration_s=1.0)
    levels = hist[:, 2] / rack.resolution_rad
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-9)


def test_torque_saturates_at_the_limit():
    gains = SmcParams().as_array()
    # large stiffness feedforward at 1 rad: 300 N·m requested, 5 N·m allowed
    torque, _ = smc_step(1.0, 0.0, 0.0, 1.0, 0.0, 300.0, gains, 5.0, 1e-3)
    assert torque == 5.0
    torque, _ = smc_step(-1.0, 0.0, 0.0, -1.0, 0.0, 300.0, gains, 5.0, 1e-3)
    assert torque == -5.0


def test_stiffness_estimate_is_projected_onto_its_bounds():
    smc = SmcParams(stiffness_max_nm_per_rad=80.0)
    gains = smc.as_array()
    # large positive s with positive angle drives k_hat down: clipped at 0
    _, k = smc_step(0.0, 0.0, 0.0, 0.5, 5.0, 1.0, gains, 100.0, 1e-3)
    assert k == 0.0
    _, k = smc_step(0.0, 0.0, 0.0, 0.5, -20.0, 79.9, gains, 100.0, 1e-3)
    assert k == 80.0


def test_ratio_scales_the_reference():
    g1 = SmcParams(ratio=1.0).as_array()
    g2 = SmcParams(ratio=2.0).as_array()
    a, _ = smc_step(0.02, 0.0, 0.0, 0.0, 0.0, 0.0, g2, 100.0, 1e-3)
    b, _ = smc_step(0.04, 0.0, 0.0, 0.0, 0.0, 0.0, g1, 100.0, 1e-3)
    assert a == b


@pytest.mark.parametrize(("motor", "load"), [(0.0, 0.0), (1.5, 0.0), (10.0, 8.0), (-3.0, -5.0)])
def test_rack_at_rest_with_net_torque_below_friction_stays_exactly_at_rest(motor, load):
    p = RackParams()
    theta, omega = 0.2, 0.0
    for _ in range(20000):
        theta, omega = rack_substep(theta, omega, motor, load, 0.05, 0.3, 2.0, 5e-5)
    assert theta == 0.2
    assert omega == 0.0
    assert p.friction_nm == 2.0


def test_rack_breaks_away_above_friction():
    h = 1e-6
    _, omega = rack_substep(0.0, 0.0, 5.0, 2.5, 0.05, 0.0, 2.0, h)
    assert omega == pytest.approx(h * 0.5 / 0.05, rel=1e-12)


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (RackParams, {"inertia_kgm2": 0.0}),
        (RackParams, {"damping_nms_per_rad": -0.1}),
        (RackParams, {"friction_nm": float("nan")}),
        (RackParams, {"resolution_rad": 0.0}),
        (RackParams, {"sample_time_s": 0.0}),
        (RackParams, {"iir_gamma": 1.0}),
        (RackParams, {"torque_limit_nm": -1.0}),
        (RackParams, {"substeps": 0}),
        (SmcParams, {"lambda_per_s": 0.0}),
        (SmcParams, {"switching_gain_nm": -1.0}),
        (SmcParams, {"boundary_layer_rad_s": 0.0}),
        (SmcParams, {"adaptation_rho": float("inf")}),
        (SmcParams, {"stiffness_max_nm_per_rad": 0.0}),
        (SmcParams, {"friction_velocity_rad_s": 0.0}),
        (SmcParams, {"model_inertia_kgm2": -0.05}),
        (SmcParams, {"ratio": 0.0}),
    ],
)
def test_bad_parameters_name_the_field(cls, kwargs):
    with pytest.raises(ParameterError) as err:
        cls(**kwargs)
    assert next(iter(kwargs)) in str(err.value)


SCRIPT = """
import numpy as np
from sbw_eval.stack.rack import RackParams, SmcParams, simulate_spring_tracking
rack, smc = RackParams(), SmcParams()
t = np.arange(1, 3001) * 1e-3
w = 2 * np.pi * 0.3
sensor = np.array([rack.resolution_rad, rack.sample_time_s, rack.iir_gamma])
h = simulate_spring_tracking(0.5 * np.sin(w * t), 0.5 * w * np.cos(w * t),
    -0.5 * w * w * np.sin(w * t), 60.0, rack.as_array(), sensor, smc.as_array(),
    rack.torque_limit_nm, rack.substeps, 0.0, 0.0)
np.save({out!r}, h)
"""


@pytest.mark.slow
def test_compiled_and_interpreted_kernels_give_the_same_history(tmp_path):
    out = {}
    for flag in ("0", "1"):
        path = str(tmp_path / f"h{flag}.npy")
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", SCRIPT.format(out=path)], check=True, env=env)
        out[flag] = np.load(path)
    # a quantizer can amplify an ulp into one level; compare the bulk closely
    np.testing.assert_allclose(out["0"], out["1"], rtol=1e-9, atol=1e-9)
