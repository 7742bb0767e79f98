"""The built-in controllers through the controller interface reproduce the recorded kernel.

``tests/sbw_eval/data/kernel_reference.npz`` holds, per case below and per float or bool
column of the time history, every 10th sample (100 Hz, the rate of the
batch's stored histories).  It was first recorded as per-column SHA-256
digests of the kernel as it was before it was split into named steps and the
controllers became plug-ins (the integer-mode loop); the values were written
from today's kernel on a machine where every column matched those digests
bit for bit, except two explained ones:

* ``position-error`` used to switch the rack's stiffness adaptation off with
  an adaptation gain ``ρ = 1e30`` and ``k̂_r(0) = 0``; (4.10) then still moved
  ``k̂_r`` by crumbs (at most 3.2e-28 N·m/rad, 1292 samples non-zero), which
  never changed a rounded torque.  The controller now declares
  ``adapts_rack_stiffness = False`` and ``k̂_r`` is exactly 0;
* ``margin_5_35`` of the ``proposed`` cases: the linearisation (6.4) behind
  the margins is now a correctly rounded sum (``exact_dot``) instead of
  ``numpy.dot`` through BLAS, whose result depended on the BLAS kernel (one
  ulp of ``B_m``).

Recorded again, on purpose, when the physics changed since: the road
estimator's stick band (4.12s) leaves a stuck rack's samples out of the
regression, and its tyre states (4.12t) take the tyre's load in phase with
``θ̇`` and ``sgn θ̇``; then the band became one velocity quantum, the lag
alignment (4.12l) came in and ``K̄_r`` was recalibrated on the truth's new
rows; each moves every estimator-fed column.

Two checks, kept apart:

* **against the recording** (made on another machine): every sample within
  the tolerance of :mod:`tests.recorded` — ``|got − want| ≤ 1e-12 · (|want| +
  max |want| of the column)``, relative 1e-12 with an absolute floor of 1e-12
  of the column's scale for values near 0; bool columns equal.  numba's
  target CPU moves the last bits (docs/testing.md: 5.5e-14 of a column's
  scale with ``NUMBA_CPU_NAME=generic``), never more;
* **on this machine**: two runs in one session give identical bytes in every
  sample of every column, and the serial and parallel kernels agree bit for
  bit.

Regenerate only on a deliberate change of the physics:
``PYTHONPATH=. python tests/sbw_eval/stack/test_kernel_reference.py`` (writes the
path below).
"""

import hashlib
import itertools
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sbw_eval.stack import kernel as K
from sbw_eval.stack.faults import ActuatorFault, Faults, SensorFault
from sbw_eval.stack.kernel import CONTROLLERS
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, model_arrays, simulate_batch
from tests.recorded import column_mismatch

REFERENCE = Path(__file__).parents[1] / "data" / "kernel_reference.npz"
DECIMATION = 10
"""Every 10th sample of the 1 kHz history is recorded (100 Hz)."""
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


def histories() -> dict[str, pd.DataFrame]:
    """The time history of every case, at 1 kHz."""
    cases = reference_cases()
    inp = reference_inputs()
    frames = simulate_batch(list(cases.values()), [inp] * len(cases))
    return dict(zip(cases, frames, strict=True))


def recorded_columns(df: pd.DataFrame) -> dict[str, np.ndarray]:
    """The float and bool columns of a history, every :data:`DECIMATION`-th sample."""
    return {
        c: np.ascontiguousarray(df[c].to_numpy()[::DECIMATION])
        for c in df.columns
        if df[c].dtype.kind in "fb"
    }


def digests(df: pd.DataFrame) -> dict[str, str]:
    """SHA-256 of every float or bool column's bytes, all samples."""
    return {
        c: hashlib.sha256(np.ascontiguousarray(df[c].to_numpy()).tobytes()).hexdigest()
        for c in df.columns
        if df[c].dtype.kind in "fb"
    }


@pytest.fixture(scope="module")
def now() -> dict[str, pd.DataFrame]:
    return histories()


@pytest.fixture(scope="module")
def stored() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(reference_cases()))
def test_built_in_histories_match_the_recorded_kernel(now, stored, case):
    got = recorded_columns(now[case])
    want = {k.split("/", 1)[1]: v for k, v in stored.items() if k.split("/", 1)[0] == case}
    assert sorted(got) == sorted(want), case
    differing = {c: why for c in want if (why := column_mismatch(got[c], want[c])) is not None}
    assert not differing, f"{case}: columns differ from the recorded kernel: {differing}"


@pytest.mark.slow
def test_the_kernel_twice_in_one_session_gives_identical_bytes(now):
    again = histories()
    for case, df in now.items():
        first, second = digests(df), digests(again[case])
        assert first == second, (case, sorted(c for c in first if first[c] != second[c]))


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
        run(*K.KernelArrays(
            cfg=cfg, inputs=np.ascontiguousarray(inp[:, start:stop]), state=state, grid_kph=grid,
            a_table=a_full, b_table=b_full, model_scalars=scalars, gammas=gammas, ef=ef,
            effd=effd, out=part,
        ))  # fmt: skip
        out[:, start:stop] = part
    return out


@pytest.mark.slow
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
    columns = {
        f"{case}/{c}": v
        for case, df in histories().items()
        for c, v in recorded_columns(df).items()
    }
    np.savez_compressed(REFERENCE, **columns)
    print(f"wrote {REFERENCE} ({len(columns)} columns)", file=sys.stderr)
