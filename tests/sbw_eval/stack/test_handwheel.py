import os
import subprocess
import sys

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.handwheel import HandWheelScenario, simulate_handwheel
from sbw_eval.stack.steering_model import RenderingCoefficients as R

SCRIPT = """
import numpy as np
from sbw_eval.stack.handwheel import HandWheelScenario, simulate_handwheel
from sbw_eval.stack.steering_model import RenderingCoefficients as R
t = np.arange(1500) * 1e-3
coeffs = R(b_m=0.01, f_m=0.3, k_f=2.0, k_m=2.0)
torque = 0.8 * np.sin(2 * np.pi * 1.3 * t)
sc = [HandWheelScenario(mode=m, theta_init_rad=0.5, duration_s=1.5, speed_kph=40.0,
      driver_torque_nm=torque, rendering=coeffs) for m in ("linear", "rendered", "continuous")]
runs = simulate_handwheel(sc)
np.save("{out}", np.stack([np.column_stack(list(r.signals.values())) for r in runs]))
"""


@pytest.mark.slow
def test_uncompiled_functions_give_the_same_histories_as_the_compiled_kernel(tmp_path):
    out = {}
    for flag in ("0", "1"):
        path = tmp_path / f"h{flag}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", SCRIPT.format(out=path)], check=True, env=env)
        out[flag] = np.load(path)
    # same float operations in the same order: identical up to fused-multiply rounding
    np.testing.assert_allclose(out["0"], out["1"], rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_batch_equals_individual_runs():
    sc = [
        HandWheelScenario(
            mode="linear", theta_init_rad=a, rendering=R(b_m=0.01, f_m=0.2, k_f=1.0, k_m=2.0)
        )
        for a in (0.2, -0.4, 0.6)
    ]
    batch = simulate_handwheel(sc)
    for s, b in zip(sc, batch, strict=True):
        single = simulate_handwheel([s])[0]
        for key in b.signals:
            np.testing.assert_array_equal(b.signals[key], single.signals[key])


@pytest.mark.slow
def test_history_table_has_units_in_column_names():
    run = simulate_handwheel(
        [HandWheelScenario(mode="continuous", theta_init_rad=0.3, speed_kph=50.0, duration_s=1.0)]
    )[0]
    df = run.to_pandas()
    assert {"time_s", "theta_rad", "omega_rad_s", "motor_torque_nm", "driver_torque_nm"} <= set(df)
    assert len(df) == 1000 and np.isfinite(df.to_numpy()).all()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"mode": "magic"}, "mode"),
        ({"mode": "linear"}, "rendering"),
        ({"mode": "rendered", "duration_s": 0.0}, "duration_s"),
        ({"mode": "rendered", "duration_s": -1.0}, "duration_s"),
        ({"mode": "rendered", "theta_init_rad": float("nan")}, "theta_init_rad"),
        ({"mode": "rendered", "rho": (1.0, 2.0, 1.0)}, "rho_f"),
    ],
)
def test_bad_scenarios(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        HandWheelScenario(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"driver_torque_nm": float("inf")}, "driver_torque_nm"),
        ({"driver_torque_nm": np.zeros(3)}, "driver_torque_nm"),
        ({"speed_kph": -5.0}, "speed_kph"),
        ({"speed_kph": float("nan")}, "speed_kph"),
    ],
)
def test_bad_inputs_are_rejected_before_simulation(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        simulate_handwheel([HandWheelScenario(mode="rendered", duration_s=1.0, **kwargs)])
