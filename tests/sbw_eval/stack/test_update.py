"""The compiled parameter update against the reference analysis."""

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import RenderingCoefficients as R
from sbw_eval.stack.update import (
    UpdateParams,
    gamma_tables,
    limited_ratios,
    reference_update,
    update_step,
)

PLANT = HandWheelParams()
SENSOR = SensorParams()


@pytest.mark.parametrize("seed", range(6))
def test_compiled_update_equals_the_reference_including_reductions(seed):
    rng = np.random.default_rng(seed)
    g, ef, effd = gamma_tables(SENSOR)
    ps = np.array([PLANT.damping_nms_per_rad, PLANT.friction_nm, SENSOR.resolution_rad,
                   SENSOR.sample_time_s])  # fmt: skip
    reduced_seen = 0
    for _ in range(40):
        # nominal models from gentle to far too stiff/damped to render passively
        base = R(b_m=rng.uniform(0, 0.3), f_m=rng.uniform(0, 0.6), k_f=rng.uniform(0, 20),
                 k_m=rng.uniform(0, 40))  # fmt: skip
        raw = tuple(rng.uniform(0.3, 1.0, 3))
        out = np.zeros(7)
        update_step(np.array(raw), np.array([base.b_m, base.f_m, base.k_f, base.k_m]), ps, g, ef,
                    effd, out)  # fmt: skip
        rho, gamma, m33a, m35, reduced = reference_update(raw, base, PLANT, SENSOR)
        np.testing.assert_allclose(out[:3], rho, rtol=1e-12)
        assert out[3] == gamma and bool(out[6]) is reduced
        assert out[4] == pytest.approx(m33a, abs=1e-12) and out[5] == pytest.approx(m35, abs=1e-12)
        assert m33a >= 0 and m35 >= 0  # every applied update is passive
        reduced_seen += reduced
    assert reduced_seen > 0  # the reduction branch was exercised


def test_limited_ratios_apply_the_floor_and_the_ceiling():
    out = np.zeros(3)
    limited_ratios(0.6, 5.0, 0.1, 0.3, 2.0, 0.3, out)
    np.testing.assert_allclose(out, [1.0, 1.0, 0.3])
    limited_ratios(0.15, 1.0, 0.7, 0.3, 2.0, 0.3, out)
    np.testing.assert_allclose(out, [0.5, 0.5, 0.7])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"rho_floor": 0.0}, "rho_floor"),
        ({"nominal_friction_nm": -1.0}, "nominal_friction_nm"),
        ({"period_s": 0.0}, "period_s"),
    ],
)
def test_bad_update_parameters(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        UpdateParams(**kwargs)
