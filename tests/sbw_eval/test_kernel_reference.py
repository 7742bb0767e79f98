"""The built-in controllers through the controller interface reproduce the pre-split kernel.

``data/kernel_reference.json`` holds per-column SHA-256 digests of the time
histories of the cases below, recorded with the kernel as it was before it was
split into named steps and the controllers became plug-ins (the integer-mode
loop).  Equality of the digests is bit-identity of every sample of every
column.

One explained difference: ``position-error`` used to switch the rack's
stiffness adaptation off with an adaptation gain ``ρ = 1e30`` and ``k̂_r(0) = 0``;
(4.10) then still moved ``k̂_r`` by crumbs (at most 3.2e-28 N·m/rad on the case
below, 1292 samples non-zero), which never changed a rounded torque.  The
controller now declares ``adapts_rack_stiffness = False`` and ``k̂_r`` is exactly
0: its column ``smc_stiffness_nm_per_rad`` differs, every other column is
identical.  Since the truth vehicle's tyre relaxation, the load dynamics of the
estimator and its excitation gate (issue 21) the file is recorded from the present
kernel: every column of every case, ``position-error``'s exact-zero ``k̂_r``
included, is compared.  Regenerate only on a deliberate change of the physics:
``PYTHONPATH=. python tests/sbw_eval/test_kernel_reference.py > REFERENCE`` (the
path below).
"""

import hashlib
import itertools
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sbw_eval.stack import kernel as K
from sbw_eval.stack.faults import ActuatorFault, Faults, SensorFault
from sbw_eval.stack.kernel import CONTROLLERS
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, model_arrays, simulate_batch

REFERENCE = Path(__file__).parent / "data" / "kernel_reference.json"
ARM = {"arm_stiffness_nm_per_rad": 30.0, "arm_damping_nms_per_rad": 0.3}
KHAT = "smc_stiffness_nm_per_rad"
BUILT_INS = ("proposed", "proposed-no-update", "rack-force", "position-error")
FAULTY = Faults(
    hand_wheel_sensor=SensorFault(noise_std_rad=2e-4, delay_samples=3, from_s=0.5),
    rack_sensor=SensorFault(dropout_probability=0.05, bias_rad=1e-3),
    actuators=ActuatorFault(torque_limit_nm=6.0, rate_limit_nm_per_s=400.0),
    seed=7,
)


def reference_inputs() -> SbwInputs:
    """1.5 s weave with a speed ramp (the coefficients re-interpolate) and a curb pulse."""
    t = np.arange(1500) * 1e-3
    return SbwInputs(
        duration_s=1.5,
        target_angle_rad=0.6 * np.sin(2 * np.pi * 0.7 * t),
        speed_mps=np.linspace(15.0, 25.0, 1500),
        mu=0.85,
        rack_disturbance_nm=np.where((t > 0.8) & (t < 0.9), 40.0, 0.0),
    )


def reference_cases() -> dict[str, SbwConfig]:
    """Every built-in nominal, and every built-in with sensor and actuator faults."""
    cases = {name: SbwConfig(controller=name, **ARM) for name in BUILT_INS}
    cases.update(
        {f"{name}+faults": SbwConfig(controller=name, faults=FAULTY, **ARM) for name in BUILT_INS}
    )
    return cases


def digests(df: pd.DataFrame) -> dict[str, str]:
    """SHA-256 (first 16 hex digits) of every float or bool column's bytes."""
    return {
        c: hashlib.sha256(np.ascontiguousarray(df[c].to_numpy()).tobytes()).hexdigest()[:16]
        for c in df.columns
        if df[c].dtype.kind in "fb"
    }


def compute() -> dict[str, dict[str, str]]:
    cases = reference_cases()
    inp = reference_inputs()
    frames = simulate_batch(list(cases.values()), [inp] * len(cases))
    return {name: digests(df) for name, df in zip(cases, frames, strict=True)}


@pytest.fixture(scope="module")
def now() -> dict[str, dict[str, str]]:
    return compute()


@pytest.mark.parametrize("case", list(reference_cases()))
def test_built_in_histories_are_bit_identical_to_the_pre_split_kernel(now, case):
    stored = json.loads(REFERENCE.read_text())[case]
    differing = sorted(c for c, d in stored.items() if now[case].get(c) != d)
    assert set(now[case]) <= set(stored), sorted(set(now[case]) - set(stored))
    assert not differing, f"{case}: columns differ from the recorded kernel: {differing}"


def test_position_error_holds_the_rack_stiffness_at_exactly_zero():
    cfg = reference_cases()["position-error"]
    (df,) = simulate_batch([cfg], [reference_inputs()])
    assert (df[KHAT] == 0.0).all()
    (adapting,) = simulate_batch([reference_cases()["rack-force"]], [reference_inputs()])
    assert adapting[KHAT].abs().max() > 1.0  # the others adapt k̂_r


def kernel_run(config: SbwConfig, inputs: SbwInputs, serial: bool, calls: int) -> np.ndarray:
    """Outputs of one scenario through the serial or parallel kernel, in ``calls`` calls."""
    table = config.steering_table()
    t_s = config.sensor.sample_time_s
    inp = np.ascontiguousarray(inputs.array(t_s, config.faults)[None])
    grid, a_full, b_full, scalars = model_arrays(table)
    cfg = config.config_row(table)[None, :].copy()
    gammas, ef, effd = config.update_tables()
    ef, effd = ef[None, :].copy(), effd[None, :].copy()
    state = np.zeros((1, K.N_KSTATE))
    K.init_state(cfg, np.zeros(1), inp[:, 0, K.I_SPEED].copy(), gammas, ef, effd, state)
    kernel = K.kernel_for(config.feel_controller())
    run = kernel.run_serial if serial else kernel.run
    out = np.zeros((1, inp.shape[1], K.N_OUT))
    edges = np.linspace(0, inp.shape[1], calls + 1).astype(int)
    for start, stop in itertools.pairwise(edges):
        part = np.zeros((1, stop - start, K.N_OUT))
        run(
            cfg, np.ascontiguousarray(inp[:, start:stop]), state, grid, a_full, b_full, scalars,
            gammas, ef, effd, part,
        )  # fmt: skip
        out[:, start:stop] = part
    return out


@pytest.mark.parametrize("faults", [Faults(), FAULTY], ids=["nominal", "faults"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_serial_and_parallel_kernels_agree_bit_for_bit(controller, faults):
    # both compile the same per-scenario loop (run_scenario): one call of the serial
    # kernel equals three consecutive calls of the parallel one exactly
    cfg = SbwConfig(controller=controller, faults=faults, **ARM)
    serial = kernel_run(cfg, reference_inputs(), serial=True, calls=1)
    parallel = kernel_run(cfg, reference_inputs(), serial=False, calls=3)
    assert np.abs(serial).max() > 0.0
    differing = [
        K.OUT_NAMES[j]
        for j in range(K.N_OUT)
        if serial[0, :, j].tobytes() != parallel[0, :, j].tobytes()
    ]
    assert not differing, f"{controller}: serial and parallel kernels differ in {differing}"


if __name__ == "__main__":
    json.dump(compute(), sys.stdout, indent=1, sort_keys=True)
    print()
