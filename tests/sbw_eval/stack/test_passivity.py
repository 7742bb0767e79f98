import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from sbw_eval.errors import ParameterError
from sbw_eval.stack.handwheel import HandWheelScenario, simulate_handwheel
from sbw_eval.stack.passivity import (
    GAMMA_SET,
    MotionBounds,
    analyze,
    effective_damping,
    filter_energy_term,
    max_passive_scale,
    select_gamma,
)
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import RenderingCoefficients as R

STABLE = R(b_m=0.012, f_m=0.35, k_f=0.15, k_m=1.4)


def test_e_f_grows_with_gamma_and_matches_the_closed_form_without_rate_bound():
    unbounded = MotionBounds(max_rate_rad_s=math.inf, max_accel_rad_s2=50.0)
    values = [filter_energy_term(g, 1e-3, unbounded) for g in (0.5, 0.85, 0.9, 0.95, 0.99, 0.999)]
    assert all(b > a for a, b in itertools.pairwise(values))
    for g, val in zip((0.5, 0.85, 0.9, 0.95, 0.99, 0.999), values, strict=True):
        assert val == pytest.approx(50.0 * 1e-3 * (1 + g) / (2 * (1 - g)), rel=1e-9)
    assert values[-1] > 100 * values[0]  # diverges as gamma -> 1


def test_e_f_with_rate_bound_grows_and_tends_to_the_rate_bound():
    b = MotionBounds(max_rate_rad_s=15.0, max_accel_rad_s2=50.0)
    vals = [filter_energy_term(g, 1e-3, b) for g in (0.85, 0.9, 0.95, 0.99, 0.999, 0.9999)]
    assert all(y > x for x, y in itertools.pairwise(vals))
    assert vals[-1] == pytest.approx(15.0, rel=0.1)
    assert vals[-1] > 10 * vals[1]


def test_e_f_is_the_worst_case_over_admissible_motion_by_linear_programming():
    # maximise (5.28) over discretised velocity profiles with |v| <= w, |dv/dt| <= a and
    # the velocity at hT zero (the wheel reverses after hT); compare with E_F
    gamma, t_s, a_max, w_max = 0.8, 1e-3, 50.0, 0.5
    n_samples, sub = 80, 10
    dt = t_s / sub
    m = n_samples * sub  # velocity pieces, going back in time from hT
    weights = np.array([(1 - gamma) ** 2 * gamma ** (n - 1) / t_s for n in range(1, n_samples + 1)])
    # objective: sum_n w_n * sum_{j < n*sub} v_j dt  -> coefficient of v_j
    c = np.array([-dt * weights[(j // sub) :].sum() for j in range(m)])
    rows, rhs = [], []
    for j in range(m):
        r = np.zeros(m)
        r[j] = 1.0
        if j > 0:
            r[j - 1] = -1.0
        rows += [r, -r]
        rhs += [a_max * dt, a_max * dt]  # |v_j - v_{j-1}| <= a dt, v_{-1} = 0
    res = linprog(c, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=[(-w_max, w_max)] * m)
    assert res.success
    lp = -res.fun
    ef = filter_energy_term(gamma, t_s, MotionBounds(max_rate_rad_s=w_max, max_accel_rad_s2=a_max))
    # piecewise-constant velocities relax the acceleration bound by half a piece, so
    # the discretised optimum lies just above the continuous worst case: no admissible
    # motion beats E_F by more than that discretisation
    assert lp == pytest.approx(ef, rel=2e-2)
    assert lp >= ef * (1 - 1e-6)


def test_thesis_verdicts():
    assert analyze(STABLE, 0.93).passive
    r72 = analyze(R(b_m=0.005, f_m=0.0, k_f=0.0, k_m=33.0), 0.92)
    assert r72.margin_5_33a < 0 and r72.verdict.startswith("fails 5.33a")
    for coeffs, g in (
        (R(b_m=0.01, f_m=0.6, k_f=2.0, k_m=3.0), 0.96),
        (R(b_m=0.01, f_m=0.6, k_f=3.0, k_m=1.5), 0.9),
        (R(b_m=0.01, f_m=0.6, k_f=200.0, k_m=3.0), 0.93),
    ):
        res = analyze(coeffs, g)
        assert res.margin_5_33a >= 0 and res.margin_5_35 < 0 and res.verdict == "fails 5.35"


def test_corrected_5_35_takes_the_max_of_5_34a_and_5_34b():
    res = analyze(STABLE, 0.93)
    # case 7.1 satisfies 5.34a only; with the text's `min` it would be non-passive
    assert res.margin_5_34a > 0 > res.margin_5_34b
    assert res.margin_5_35 == max(res.margin_5_34a, res.margin_5_34b)


def test_margins_match_hand_computation():
    res = analyze(STABLE, 0.93)
    delta, t = np.deg2rad(0.1), 1e-3
    quant = res.e_f + 0.07 * delta / t
    assert res.margin_5_33a == pytest.approx(0.011 - 0.5 * t * 1.4)
    assert res.margin_5_34a == pytest.approx(0.25 - 0.7 * delta - (0.012 + 0.35 * 0.15) * quant)
    assert res.margin_5_34b == pytest.approx(0.25 - 0.35 - 0.7 * delta - 0.012 * quant)


def amplitude_growth(k_m):
    plant = HandWheelParams(friction_nm=0.0, substeps=50)
    sensor = SensorParams(resolution_rad=1e-12)
    sc = HandWheelScenario(
        mode="linear",
        theta_init_rad=0.1,
        duration_s=3.0,
        plant=plant,
        sensor=sensor,
        rendering=R(b_m=0.0, f_m=0.0, k_f=0.0, k_m=k_m),
    )
    theta = simulate_handwheel([sc])[0].signals["theta_rad"]
    return np.abs(theta[-500:]).max() / np.abs(theta[:500]).max()


@pytest.mark.slow
def test_5_33a_boundary_separates_growth_from_decay_in_pure_stiffness_rendering():
    boundary = 2 * 0.011 / 1e-3  # K_m = 2 B_s / T
    assert analyze(R(b_m=0, f_m=0, k_f=0, k_m=0.9 * boundary), 0.9).margin_5_33a > 0
    assert analyze(R(b_m=0, f_m=0, k_f=0, k_m=1.1 * boundary), 0.9).margin_5_33a < 0
    assert amplitude_growth(0.9 * boundary) < 0.9
    assert amplitude_growth(1.1 * boundary) > 1.1


def test_effective_damping_is_positive_and_falls_with_gamma():
    vals = [effective_damping(0.05, g) for g in GAMMA_SET]
    assert all(v > 0 for v in vals)
    assert all(b < a for a, b in itertools.pairwise(vals))
    assert vals[0] == pytest.approx(4 * 0.05, rel=0.05)  # D ~ 1 at low frequency


def test_select_gamma_returns_a_passive_choice():
    choice = select_gamma(STABLE)
    assert choice.result.passive and not choice.reduced and choice.scale == 1.0
    assert choice.gamma in GAMMA_SET


def test_select_gamma_reduces_coefficients_when_no_gamma_is_passive():
    hot = R(b_m=0.2, f_m=0.6, k_f=5.0, k_m=30.0)
    assert not any(analyze(hot, g).passive for g in GAMMA_SET)
    choice = select_gamma(hot)
    assert choice.reduced and 0 < choice.scale < 1
    assert choice.result.passive
    assert choice.scale == pytest.approx(0.999 * max(max_passive_scale(hot, g) for g in GAMMA_SET))


@pytest.mark.parametrize("gamma", [1.0, 1.5, -0.01, float("nan"), float("inf")])
def test_bad_gamma_is_rejected(gamma):
    with pytest.raises(ParameterError, match="gamma"):
        analyze(STABLE, gamma)


@pytest.mark.parametrize("field", ["b_m", "f_m", "k_f", "k_m"])
def test_negative_or_nan_coefficients_are_rejected(field):
    for bad in (-1.0, float("nan")):
        kwargs = {"b_m": 0.01, "f_m": 0.1, "k_f": 1.0, "k_m": 1.0, field: bad}
        with pytest.raises(ParameterError, match=field):
            analyze(R(**kwargs), 0.9)


@pytest.mark.parametrize(
    "kwargs", [{"max_rate_rad_s": 0.0}, {"max_accel_rad_s2": -1.0}, {"max_accel_rad_s2": math.nan}]
)
def test_bad_motion_bounds(kwargs):
    with pytest.raises(ParameterError, match=next(iter(kwargs))):
        MotionBounds(**kwargs)


# --- Fig. 6.1: maximum passive damping against γ and the γ criterion -------------------------
def test_default_bounds_put_the_maximum_passive_damping_inside_the_gamma_set():
    from sbw_eval.stack.passivity import GAMMA_SET, MotionBounds, max_passive_damping
    from sbw_eval.stack.steering_model import ArtificialSteeringModel

    model = ArtificialSteeringModel().linearize(80.0)
    b = [max_passive_damping(model, g) for g in GAMMA_SET]
    best = int(np.argmax(b))
    assert 0 < best < len(GAMMA_SET) - 1  # interior maximum, as Fig. 6.1
    assert GAMMA_SET[best] == pytest.approx(0.92)
    strict = MotionBounds(max_rate_rad_s=15.0, max_accel_rad_s2=50.0)
    b_strict = [max_passive_damping(model, g, bounds=strict) for g in GAMMA_SET]
    assert int(np.argmax(b_strict)) == 0  # with those bounds it falls off from 0.85 on


def test_max_passive_damping_is_the_root_of_5_35():
    from sbw_eval.stack.passivity import max_passive_damping

    for g in (0.85, 0.9, 0.95):
        b_max = max_passive_damping(STABLE, g)
        at = R(b_m=b_max, f_m=STABLE.f_m, k_f=STABLE.k_f, k_m=STABLE.k_m)
        assert analyze(at, g).margin_5_35 == pytest.approx(0.0, abs=1e-12)
        above = R(b_m=b_max * 1.01, f_m=STABLE.f_m, k_f=STABLE.k_f, k_m=STABLE.k_m)
        assert not analyze(above, g).passive
    hot = R(b_m=0.0, f_m=0.0, k_f=0.0, k_m=100.0)  # fails 5.33a at any damping
    assert max_passive_damping(hot, 0.9) == -math.inf


def test_gamma_rules_capacity_and_rendered():
    rendered = select_gamma(STABLE, rule="rendered")
    capacity = select_gamma(STABLE)
    assert rendered.gamma == 0.85  # the literal (6.5): the smallest passive γ
    assert capacity.gamma == 0.92  # the largest admissible effective damping
    assert not rendered.reduced and not capacity.reduced
    with pytest.raises(ParameterError, match="rule"):
        select_gamma(STABLE, rule="largest")


def test_gamma_follows_the_sensor():
    from sbw_eval.stack.sensors import DEG

    coarse = SensorParams(resolution_rad=0.2 * DEG)
    aux = SensorParams(resolution_rad=0.5 * DEG, sample_time_s=5e-3)
    assert select_gamma(STABLE).gamma == 0.92
    assert select_gamma(STABLE, sensor=coarse).gamma == 0.94
    assert select_gamma(STABLE, sensor=aux).gamma == 0.85


@pytest.mark.parametrize("bounds", ["default", "strict"])
def test_verdicts_of_the_thesis_cases_hold_with_either_bounds(bounds):
    from sbw_eval.stack.passivity import MotionBounds
    from sbw_eval.studies.thesis_cases import CASES

    b = (
        MotionBounds()
        if bounds == "default"
        else MotionBounds(max_rate_rad_s=15.0, max_accel_rad_s2=50.0)
    )
    verdicts = {case: analyze(c, g, bounds=b).verdict for case, (_, c, g) in CASES.items()}
    assert verdicts == {
        "7.1": "passive", "7.2": "fails 5.33a", "7.3": "fails 5.35", "7.4": "fails 5.35",
        "7.5": "fails 5.35",
    }  # fmt: skip
