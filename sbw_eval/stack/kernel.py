"""The compiled 1 kHz loop of the whole SBW vehicle, batched over scenarios.

One call of :func:`run_sbw` advances many independent scenarios over many
milliseconds: hand-wheel plant and sensor chain, steering model and feel
controller, rack plant with its sensor and adaptive sliding-mode control,
truth vehicle with friction, road estimator and passivity-based parameter
update.  Scenario settings are rows of a float array (columns ``C_*``,
filled by :meth:`sbw_eval.stack.config.SbwConfig.config_row`), inputs per
sample are ``(n, m, N_IN)`` (columns ``I_*``), outputs ``(n, m, N_OUT)``
(columns ``O_*``, names in :data:`OUT_NAMES`) and the state ``(n, N_KSTATE)``
(columns ``K_*``): every column is declared once in
:mod:`sbw_eval.stack.layout`, and the arrays of one call travel as
:class:`KernelArrays`.

A sample is four named compiled steps around the estimator and the update:
:func:`sense_step` (both angle sensors with their faults, the rack's and the
reference's finite differences), :func:`command_step` (the feel controller's
step, :mod:`sbw_eval.stack.controllers`, and the rack's sliding-mode control),
:func:`actuate_step` (the hand-wheel actuator: saturation and slew, the
rack motor's loss) and :func:`advance_step` (truth vehicle, both plants).
The Python reference loop (:func:`sbw_eval.stack.simulate.run_reference`)
calls the same steps and swaps only the estimator (filterpy there,
:func:`kalman_step_inplace` here) and the update (``select_gamma`` there,
:func:`update_step` here).

Feel controllers are plug-ins (:class:`sbw_eval.stack.controllers.FeelController`).
:func:`run_sbw` runs the built-ins (``C_MODE`` picks one); :func:`kernel_for`
compiles a copy of the same source whose command step calls a user's
controller, once per controller and process.  Each controller has its own
parameter columns (``C_CTRL_P``) and state (``K_CTRL_X``).

The kernel allocates nothing per call: its scratch arrays are state columns
(``K_WS_*``) and the divergence flags it returns are a view of the state
(``K_CALL_DIVERGED``).  The samples of one scenario are advanced by
:func:`run_scenario`, compiled without reference counting
(:func:`sbw_eval.stack.jit.njit_borrowed`): numba otherwise increments and
decrements the state's reference count, an atomic operation behind an opaque
call, for every view a step binds (about 60 times a sample, more than half of
the sample's time).  :func:`run_sbw` and :func:`run_sbw_serial` call the same
compiled loop, so they agree bit for bit.

Sensor and actuator faults (:mod:`sbw_eval.stack.faults`, semantics there)
are configuration columns (``C_HW_PERIOD`` … ``C_RK_LOST``), their noise and
dropout draws are inputs (``I_HW_NOISE`` … ``I_RK_DROP``), and the delay
ring buffers, update ages and the motor-rate limiter are state
(``K_HW_AGE`` … ``K_RK_BUF``): the kernel itself draws nothing.  Without
faults every sample computes exactly what it did before they existed.

Order within a sample ``h``: sense both angles (5.1a, 5.2b, 5.3), estimate
(4.12–4.14) with the rack torque applied over the previous sample, move the
elastic equilibrium (3.8), update ρ and γ (6.2–6.6) with the ρ_k change paid
from the update's energy tank and fill the tank (U.1–U.5), compute the feel
command (6.2, 6.8, 6.9) and the rack command (4.9, 4.10), evaluate the truth
vehicle at the rack steer (3.6 of SPEC), then integrate both plants over the
sample with the commands held.
"""

# ruff: noqa: F405  (the layout's indices come from the star import of sbw_eval.stack.layout)
from __future__ import annotations

import types
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import prange

from sbw_eval.stack.actuators import ACT_DIRECT, N_ACT_PARAMS, N_ACT_STATE, actuator_torque
from sbw_eval.stack.controllers import (
    MAX_PARAMS,
    MAX_STATE,
    N_SIG,
    SIG_A_SUM,
    SIG_B_SUM,
    SIG_F_SEN,
    SIG_OMEGA_IIR,
    SIG_RACK_ACCEL,
    SIG_RACK_MOTOR_PREV,
    SIG_RACK_OMEGA,
    SIG_RACK_SEN,
    SIG_SAMPLE_TIME,
    SIG_SPEED_MPS,
    SIG_THETA0,
    SIG_THETA_SEN,
    SIG_TORQUE_SEN,
    FeelController,
)
from sbw_eval.stack.controllers.builtin import BUILT_INS, builtin_step
from sbw_eval.stack.controllers.plugin import (
    StepOutputError,
    check_step_output,
    checked_compiled_step,
    guard_kernel_entry,
)
from sbw_eval.stack.estimator import (
    N_PREFILTER,
    align_pole,
    align_step,
    band_step,
    excitation_step,
    kalman_step_decoupled,
    kalman_step_inplace,
    prefilter_into,
    project_into,
    rack_part_jit,
    regression_into,
    stick_band_of,
)
from sbw_eval.stack.jit import (
    NO_NRT,
    WITH_NRT,
    njit,
    njit_borrowed,
    njit_parallel,
    njit_step,
    serial_twin,
)
from sbw_eval.stack.lateral_load import (
    MAX_TYRE_DAMPING_POINTS,
    N_DYNAMICS,
    N_DYNAMICS_STATE,
    dynamic_steer_step,
    dynamics_steady_state,
    lateral_stiffness,
    tyre_damping_at,
)
from sbw_eval.stack.layout import *  # noqa: F403  (the indices: numba reads them as globals)
from sbw_eval.stack.plant import plant_substep_pre
from sbw_eval.stack.rack import smc_step
from sbw_eval.stack.sensors import iir_lowpass, sense_and_filter
from sbw_eval.stack.steering_model import (
    N_DAMP,
    N_STIFF,
    coefficient_sum,
    equilibrium_rate,
    equilibrium_scale,
    interp_coefficients,
)
from sbw_eval.stack.update import (
    fill_is_nonnegative,
    fixed_update,
    limited_ratios,
    passive_change,
    passive_stiffness_target,
    spring_potential,
    tank_after_sample,
    tank_after_update,
    update_step,
)
from sbw_eval.stack.vehicle import N_PARAMS as N_VEH
from sbw_eval.stack.vehicle import N_STATE as N_VEH_STATE
from sbw_eval.stack.vehicle import O_ALPHA_FRONT as VO_ALPHA
from sbw_eval.stack.vehicle import O_AY, O_FY_FRONT, O_MZ_FRONT, O_RACK_LOAD, S_R, vehicle_step_into
from sbw_eval.stack.vehicle import P_RATIO as VP_RATIO

CONTROLLERS = tuple(BUILT_INS)
"""Built-in feel controllers (:mod:`sbw_eval.stack.controllers.builtin`) in registry order:
``C_MODE`` is the index here (:data:`~sbw_eval.stack.controllers.builtin.MODE`)."""


@njit_borrowed
def advance_plants(
    theta: float, omega: float, rack: float, rack_omega: float,
    motor_torque: float, rack_motor_torque: float, rack_load: float,
    driver_torque: float, target_angle: float, cfg: np.ndarray,
) -> tuple[float, float, float, float, float]:  # fmt: skip
    """Integrate hand wheel (2.2) and rack (4.8) over one sample, commands held.

    The driver torque is ``T_sw = T_in + K_arm (θ_target − θ) − B_arm θ̇``,
    evaluated on the true state at every sub-step (an arm is continuous).

    Returns
    -------
    tuple of float
        Hand-wheel angle, rate, rack steer, rack rate at the end of the sample
        and the mean driver torque over it [N·m].
    """
    t_s = cfg[C_T]
    n_hw = int(cfg[C_HW_SUB])
    h = t_s / n_hw
    gain = h / cfg[C_HW_J]
    inv_imp = 1.0 / (1.0 + gain * cfg[C_HW_B])
    f_s = cfg[C_HW_F]
    k_arm = cfg[C_ARM_K]
    b_arm = cfg[C_ARM_B]
    t_sw_mean = 0.0
    for _ in range(n_hw):
        t_sw = driver_torque + k_arm * (target_angle - theta) - b_arm * omega
        t_sw_mean += t_sw
        theta, omega = plant_substep_pre(
            theta, omega, t_sw - motor_torque, f_s, h, gain, inv_imp
        )  # (2.2)
    t_sw_mean /= n_hw
    n_rk = int(cfg[C_RK_SUB])
    hr = t_s / n_rk
    gain_r = hr / cfg[C_RK_M]
    inv_imp_r = 1.0 / (1.0 + gain_r * cfg[C_RK_B])
    applied = rack_motor_torque - rack_load
    f_r = cfg[C_RK_F]
    for _ in range(n_rk):
        rack, rack_omega = plant_substep_pre(
            rack, rack_omega, applied, f_r, hr, gain_r, inv_imp_r
        )  # (4.8)
    return theta, omega, rack, rack_omega, t_sw_mean


@njit_borrowed
def sense_with_faults(
    value: float, h: int, period: int, delay: int, bias: float, noise: float, dropped: float,
    stuck_from: float, buf: np.ndarray, buf_start: int, sensed_prev: float,
    filtered_prev: float, age: int, resolution: float, inv_resolution: float,
    sample_time: float, inv_sample_time: float, gamma: float,
) -> tuple[float, float, int, float]:  # fmt: skip
    """One sample of a (possibly degraded) angle sensor chain, (5.1a), (5.2b), (5.3).

    Semantics in :mod:`sbw_eval.stack.faults`.  With no fault (period 1, no
    delay, bias, noise, dropout or sticking) this is
    :func:`sbw_eval.stack.sensors.sense_and_filter` bit for bit.

    Parameters
    ----------
    value
        True angle now [rad].
    h
        Absolute sample index [-].
    period, delay
        Update period and delay [samples].
    bias, noise
        Offset and this sample's noise draw [rad].
    dropped
        > 0.5 if this sample's update is lost.
    stuck_from
        Sample from which the output is frozen, or -1.
    buf, buf_start
        State array holding the ring buffer of past angles at
        ``buf[buf_start : buf_start + BUF_LEN]`` (written only with a delay).
    sensed_prev, filtered_prev
        Held angle [rad] and filtered velocity [rad/s].
    age
        Samples since the last received update, before this sample.
    resolution, inv_resolution
        ``Δ`` [rad] and ``1/Δ`` [1/rad].
    sample_time, inv_sample_time
        Kernel sample time ``T`` [s] and ``1/T`` [1/s].
    gamma
        IIR coefficient [-].

    Returns
    -------
    tuple
        Sensed angle [rad], filtered velocity [rad/s], samples since the last
        received update (0 if received now), and ``1/Δt`` of the finite
        difference taken now [1/s] (0 if nothing was received).
    """
    if delay > 0:
        buf[buf_start + h % BUF_LEN] = value
        value = buf[buf_start + (h - delay + BUF_LEN) % BUF_LEN]
    age += 1
    if (period > 1 and h % period != 0) or dropped > 0.5:
        return sensed_prev, filtered_prev, age, 0.0  # held: no update received
    inv_dt = inv_sample_time if age == 1 else 1.0 / (age * sample_time)  # FD over the gap
    if stuck_from >= 0.0 and h >= stuck_from:
        return sensed_prev, iir_lowpass(filtered_prev, 0.0, gamma), 0, inv_dt  # (5.3)
    sensed, filtered = sense_and_filter(
        value + bias + noise, sensed_prev, filtered_prev, resolution, inv_resolution, inv_dt, gamma
    )  # (5.1a), (5.2b), (5.3)
    return sensed, filtered, 0, inv_dt


@njit
def switched(from_sample: float, h: int) -> bool:
    """Whether a sensor switch at ``from_sample`` (-1: from the start) has happened at ``h``."""
    return from_sample < 0.0 or h >= from_sample


@njit
def phase_start(row_length: int, n_gamma: int, after: bool) -> int:
    """First column of the γ table of one phase in a row of ``row_length`` columns.

    A row holds ``[before | after]`` (``2 n_gamma`` columns) or one table for both.
    """
    return n_gamma if row_length == 2 * n_gamma and after else 0


@njit
def phase_tables(row: np.ndarray, n_gamma: int, after: bool) -> np.ndarray:
    """The γ table of one phase: ``row`` holds ``[before | after]`` or one table for both."""
    if row.shape[0] == 2 * n_gamma and after:
        return row[n_gamma : 2 * n_gamma]
    return row[:n_gamma]


@njit
def hand_wheel_sensor_now(c: np.ndarray, after: bool, plant_sensor: np.ndarray) -> int:
    """Write ``(Δ_s, N T)`` of the hand-wheel sensor in use into ``plant_sensor[2:4]``.

    Returns the update period ``N`` [samples] of that sensor.
    """
    period = max(1, int(c[C_HW_PERIOD])) if after else 1
    plant_sensor[2] = c[C_HW_DELTA] if after else c[C_HW_DELTA0]
    plant_sensor[3] = c[C_T] * period  # the update sees the sensor's period
    return period


@njit
def rack_sensor_now(c: np.ndarray, after: bool) -> tuple[int, float]:
    """Update period [samples] and resolution ``Δ_r`` [rad] of the rack sensor in use."""
    if after:
        return max(1, int(c[C_RK_PERIOD])), c[C_RK_DELTA]
    return 1, c[C_RK_DELTA0]


@njit
def rack_sensor_terms(
    c: np.ndarray, rk_gamma: float, rk_delta: float, rk_period: int, t_s: float
) -> tuple[float, float]:
    """The estimator's stick band [rad/s] (4.12s) and lag-alignment pole [-] (4.12l).

    For the rack sensor in use: IIR coefficient ``rk_gamma``, resolution
    ``rk_delta`` [rad], an update every ``rk_period`` samples of ``t_s`` [s]
    (:func:`~sbw_eval.stack.estimator.stick_band_of`,
    :func:`~sbw_eval.stack.estimator.align_pole`; the pole is 0 with the
    alignment off).
    """
    period_s = rk_period * t_s
    stick = stick_band_of(c[C_EST_STICK_BAND], c[C_EST_STICK_QUANTA], rk_gamma, rk_delta, period_s)
    a_pole = align_pole(rk_gamma, period_s, t_s) if c[C_EST_ALIGN] > 0.5 else 0.0
    return stick, a_pole


@njit
def init_state(
    cfg: np.ndarray,
    theta_init: np.ndarray,
    speed0: np.ndarray,
    gammas: np.ndarray,
    ef: np.ndarray,
    effd: np.ndarray,
    state: np.ndarray,
) -> None:
    """Initial state of a batch: wheel held at rest, rack aligned, filters steady.

    Parameters
    ----------
    cfg
        ``(n, N_CFG)`` configuration rows.
    theta_init
        ``(n,)`` initial hand-wheel angles [rad].
    speed0
        ``(n,)`` speed at the first sample [m/s] (starts ``k̂_r`` at ``K̄_r(v)``).
    gammas, ef, effd
        γ tables (see :func:`run_sbw`).
    state
        ``(n, N_KSTATE)``, written in place.
    """
    n = cfg.shape[0]
    ones = np.ones(3)
    for s in range(n):
        c = cfg[s]
        st = state[s]
        st[:] = 0.0
        upd = st[K_WS_UPD : K_WS_UPD + 7]
        plant_sensor = st[K_WS_PLANT_SENSOR : K_WS_PLANT_SENSOR + 4]
        base = c[C_BASE_BM : C_BASE_BM + 4]
        theta = theta_init[s]
        st[K_THETA] = theta
        st[K_RACK] = theta
        # what the sensors showed before the run (the wheel was held at theta)
        hw_on = switched(c[C_HW_FROM], 0)
        rk_on = switched(c[C_RK_FROM], 0)
        plant_sensor[0] = c[C_HW_B]
        plant_sensor[1] = c[C_HW_F]
        hw_period = hand_wheel_sensor_now(c, hw_on, plant_sensor)
        hw_d = plant_sensor[2]
        rk_period, rk_d = rack_sensor_now(c, rk_on)
        st[K_SEN_PREV] = hw_d * np.floor((theta + c[C_HW_BIAS]) / hw_d + 0.5)
        st[K_RK_SEN_PREV] = rk_d * np.floor((theta + c[C_RK_BIAS]) / rk_d + 0.5)
        st[K_HW_AGE] = hw_period - 1.0  # the first sample is an update instant
        st[K_RK_AGE] = rk_period - 1.0
        for j in range(BUF_LEN):
            st[K_HW_BUF + j] = theta
            st[K_RK_BUF + j] = theta
        # the adaptive stiffness starts at the nominal load model, or is held at 0
        if c[C_RK_ADAPT] > 0.5:
            st[K_KHAT] = lateral_stiffness(speed0[s], c[C_A1], c[C_A2], c[C_A3])
        for j in range(4):
            st[K_X + j] = c[C_X0 + j]
            st[K_P + 5 * j] = c[C_P0 + j]
        st[K_EXC_MEAN] = st[K_RK_SEN_PREV]  # the gate starts at rest (variance 0)
        st[K_ALIGN] = st[K_TMR_PREV]  # the lag alignment starts at rest (4.12l)
        st[K_ALIGN + 1] = st[K_RK_SEN_PREV]
        ld = c[C_LD : C_LD + N_DYNAMICS]
        if ld[0] > 0.0:  # the load dynamics start in their steady state
            dynamics_steady_state(
                st[K_LD_EST : K_LD_EST + N_DYNAMICS_STATE], st[K_RK_SEN_PREV], speed0[s], ld
            )  # on the sensed rack steer, as the estimator sees it
            dynamics_steady_state(
                st[K_LD_TRUE : K_LD_TRUE + N_DYNAMICS_STATE], theta, speed0[s], ld
            )
        for j in range(MAX_STATE):
            st[K_CTRL_X + j] = c[C_CTRL_X0 + j]
        st[K_LAST_SPEED] = -1.0
        st[K_CALL_DIVERGED] = -1.0
        n_g = gammas.shape[0]
        ef_now = phase_tables(ef[s], n_g, hw_on)
        # γ and ρ until the first update, and of the fixed-parameter controllers: the
        # update at ρ = 1 ...
        update_step(
            ones, base, plant_sensor, gammas, ef_now, phase_tables(effd[s], n_g, hw_on), upd,
            int(c[C_UPD_GAMMA_RULE]),
        )  # fmt: skip
        if c[C_CTRL_UPDATE] < 0.5 and c[C_FIX_GAMMA] > 0.0 and hw_on:
            # ... but a fixed design is made for the nominal sensor: its margins on the
            # degraded one fitted
            design = c[C_FIX_RHO_D : C_FIX_RHO_K + 1]
            fixed_update(design, c[C_FIX_GAMMA], base, plant_sensor, gammas, ef_now, upd)
            upd[6] = c[C_FIX_REDUCED]
        for j in range(7):
            st[K_RHO_D + j] = upd[j]
        st[K_DIVERGED] = -1.0


@njit_borrowed
def model_at_speed(
    v_kph: float, speed: float, grid_kph: np.ndarray, a_table: np.ndarray, b_table: np.ndarray,
    c: np.ndarray, st: np.ndarray, a: np.ndarray, b: np.ndarray,
) -> None:  # fmt: skip
    """Steering-model coefficients (3.6), their basis sums, ``K̄_r`` and ``b̄_t`` at a speed.

    Written into ``a`` and ``b`` (views of ``K_WS_A``, ``K_WS_B``), ``K_A_SUM``,
    ``K_B_SUM``, ``K_KBAR``,
    ``K_B_TYRE`` and ``K_LAST_SPEED``; called only when the speed changes.
    """
    interp_coefficients(v_kph, grid_kph, a_table, a)
    interp_coefficients(v_kph, grid_kph, b_table, b)
    st[K_A_SUM] = coefficient_sum(a, N_STIFF - 1)
    st[K_B_SUM] = coefficient_sum(b, N_DAMP - 1)
    st[K_KBAR] = lateral_stiffness(speed, c[C_A1], c[C_A2], c[C_A3])
    st[K_B_TYRE] = tyre_damping_at(
        speed,
        c[C_BT_V : C_BT_V + MAX_TYRE_DAMPING_POINTS],
        c[C_BT_B : C_BT_B + MAX_TYRE_DAMPING_POINTS],
        int(c[C_BT_N]),
    )  # fmt: skip  (when the speed changes only)
    st[K_LAST_SPEED] = v_kph


@njit_step
def sense_step(
    theta: float, rack: float, h: int, draws: tuple[float, float, float, float],
    st: np.ndarray, hw_period: int, hw_delay: int, hw_bias: float, hw_stuck: float, delta: float,
    inv_delta: float, rk_period: int, rk_delay: int, rk_bias: float, rk_stuck: float,
    rk_delta: float, inv_rk_delta: float, t_s: float, inv_t: float, gamma: float,
    rk_gamma: float,
    sen_prev: float, w_iir: float, hw_age: int, rk_sen_prev: float, rk_iir: float, rk_age: int,
    rk_accel: float, ref_rate_prev: float, ref_accel: float,
) -> tuple[float, float, int, float, float, int, float, float, float]:  # fmt: skip
    """Sense step: both angle sensors with their faults and the finite differences.

    Hand wheel (5.1a), (5.2b), (5.3) with IIR coefficient ``gamma``; rack
    (4.11), (4.12) with ``C_RK_GAMMA``; the rack acceleration is the finite
    difference of its filtered velocity over the last update gap and the
    reference acceleration (the SMC's feedforward) the low-passed finite
    difference of the hand-wheel velocity.

    Returns
    -------
    tuple
        ``θ_sen, ω_IIR, hw_age, θ_r,sen, ω_r, rk_age, θ̈_r, ω_ref,prev, θ̈_ref``.
    """
    hw_noise, hw_drop, rk_noise, rk_drop = draws
    sen, w_iir, hw_age, _ = sense_with_faults(
        theta, h, hw_period, hw_delay, hw_bias, hw_noise, hw_drop,
        hw_stuck, st, K_HW_BUF, sen_prev, w_iir, hw_age, delta, inv_delta, t_s, inv_t,
        gamma,
    )  # fmt: skip
    rk_omega_prev = rk_iir
    rk_sen, rk_iir, rk_age, inv_dt = sense_with_faults(
        rack, h, rk_period, rk_delay, rk_bias, rk_noise, rk_drop,
        rk_stuck, st, K_RK_BUF, rk_sen_prev, rk_iir, rk_age, rk_delta, inv_rk_delta,
        t_s, inv_t, rk_gamma,
    )  # fmt: skip
    if inv_dt > 0.0:  # a rack update arrived
        rk_accel = (rk_iir - rk_omega_prev) * inv_dt  # FD of the filtered velocity
    ref_accel = rk_gamma * ref_accel + (1.0 - rk_gamma) * (w_iir - ref_rate_prev) * inv_t
    return sen, w_iir, hw_age, rk_sen, rk_iir, rk_age, rk_accel, w_iir, ref_accel


@njit_step
def torque_sensor_step(
    h: int, period: int, resolution: float, inv_resolution: float, torque: float, held: float
) -> float:
    """Column-torque sensor: ``Δ_T round(T_sw / Δ_T)`` every ``period`` samples, held between.

    Measures the driver torque of the previous sample (the torsion bar's
    torque between the hand and the wheel) with resolution ``Δ_T`` [N·m], as
    the angle sensor (5.1a) does the angle.
    """
    if period > 1 and h % period != 0:
        return held
    return resolution * np.floor(torque * inv_resolution + 0.5)


@njit_step
def signal_constants(sig: np.ndarray, f_sen: float, t_s: float, a_sum: float, b_sum: float) -> None:
    """Write the signals that change with the speed at most (``SIG_F_SEN`` … ``SIG_B_SUM``)."""
    sig[SIG_F_SEN] = f_sen
    sig[SIG_SAMPLE_TIME] = t_s
    sig[SIG_A_SUM] = a_sum
    sig[SIG_B_SUM] = b_sum


feel_step = builtin_step
"""The feel controller called by :func:`command_step`: the built-ins here; a copy of the
kernel made by :func:`kernel_for` binds a plug-in's step instead."""


@njit_step
def command_step(
    mode: int, adapt: bool, rk_limit: float, t_s: float, sig: np.ndarray, a: np.ndarray,
    b: np.ndarray, rho: np.ndarray, p: np.ndarray, xc: np.ndarray, gains: np.ndarray,
    sen: float, w_iir: float, theta0_felt: float, rk_sen: float, rk_iir: float,
    rk_accel: float, t_mr_prev: float, ref_accel: float, k_hat: float, speed: float,
    torque_sen: float,
) -> tuple[float, float, float, float, float]:  # fmt: skip
    """Command step: the feel controller's step and the rack's sliding-mode control.

    The controller sees the signals of :mod:`sbw_eval.stack.controllers`
    (``SIG_*``, written into ``sig``, the state's ``K_WS_SIG``; those that
    change per sample here, the rest by :func:`signal_constants`), the
    coefficients ``a``, ``b`` at this speed, ``ρ``, its parameters ``p``
    (``C_CTRL_P``) and its state ``xc`` (``K_CTRL_X``, advanced in place);
    ``gains`` are the rack control's (``C_SMC``).  All arrays are views made
    once per call.  The rack control is (4.9), (4.10) with torque limit
    ``rk_limit``; without ``adapt`` (``C_RK_ADAPT`` = 0) it does not adapt
    ``k̂_r``.  ``mode`` is ``C_MODE`` (which built-in; a plug-in ignores it).

    Returns
    -------
    tuple of float
        Hand-wheel torque command, its model and spring parts [N·m], rack
        motor command [N·m] and ``k̂_r`` after the sample [N·m/rad].
    """
    sig[SIG_THETA_SEN] = sen
    sig[SIG_OMEGA_IIR] = w_iir
    sig[SIG_THETA0] = theta0_felt
    sig[SIG_RACK_SEN] = rk_sen
    sig[SIG_RACK_OMEGA] = rk_iir
    sig[SIG_RACK_ACCEL] = rk_accel
    sig[SIG_RACK_MOTOR_PREV] = t_mr_prev
    sig[SIG_SPEED_MPS] = speed
    sig[SIG_TORQUE_SEN] = torque_sen
    t_cmd, t_f, t_add = feel_step(mode, sig, a, b, rho, p, xc)
    t_mr, k_new = smc_step(
        sen, w_iir, ref_accel, rk_sen, rk_iir, k_hat, gains, rk_limit, t_s
    )  # (4.9), (4.10)
    if adapt:
        k_hat = k_new
    return t_cmd, t_f, t_add, t_mr, k_hat


@njit_step
def actuate_step(
    kind: int, act_p: np.ndarray, act_x: np.ndarray, tm_limit: float, tm_step: float,
    rk_lost: float, h: int, t_cmd: float, t_hap_prev: float, t_mr: float, theta: float,
    omega: float, t_s: float,
) -> tuple[float, float, float]:  # fmt: skip
    """Actuate step: the torques the motors deliver for the commands.

    Hand wheel: the command limited by the saturation ``tm_limit`` [N·m] and
    largest change per sample ``tm_step`` [N·m] (``C_TM_LIMIT``,
    ``C_TM_RATE`` · T; faults, negative: none), then the actuator ``kind``
    (:mod:`sbw_eval.stack.actuators`; parameters ``act_p``, state ``act_x``
    advanced in place) at the true angle ``theta`` and rate ``omega``; rack:
    lost from sample ``rk_lost`` on (``C_RK_LOST``, -1: never).

    Returns
    -------
    tuple of float
        Hand-wheel torque delivered, rack motor torque delivered and the
        limited hand-wheel command (the slew's memory) [N·m].
    """
    t_hap = t_cmd
    if tm_limit >= 0.0:  # hand-wheel motor saturation
        t_hap = min(max(t_hap, -tm_limit), tm_limit)
    if tm_step >= 0.0:  # and slew rate
        t_hap = min(max(t_hap, t_hap_prev - tm_step), t_hap_prev + tm_step)
    delivered = t_hap
    if kind != ACT_DIRECT:
        delivered = actuator_torque(kind, act_p, act_x, t_hap, theta, omega, t_s)
    t_mr_out = 0.0 if (rk_lost >= 0.0 and h >= rk_lost) else t_mr  # rack motor lost
    return delivered, t_mr_out, t_hap


@njit_step
def advance_step(
    c: np.ndarray, t_s: float, veh_p: np.ndarray, veh: np.ndarray, vout: np.ndarray,
    driver_torque: float, target_angle: float, disturbance: float,
    theta: float, omega: float, rack: float, rack_omega: float, t_hap: float, t_mr_out: float,
    speed: float, mu: float,
) -> tuple[float, float, float, float, float]:  # fmt: skip
    """Advance step: truth vehicle at the rack steer, then both plants over the sample.

    The vehicle (``vehicle_step_into``, outputs in ``vout``) gives the rack
    load; the plants integrate with the delivered torques held
    (:func:`advance_plants`).

    Returns
    -------
    tuple of float
        Hand-wheel angle, rate, rack steer, rate after the sample and the mean
        driver torque over it [N·m].
    """
    vehicle_step_into(veh, rack / veh_p[VP_RATIO], speed, mu, t_s, veh_p, vout)
    load = vout[O_RACK_LOAD] + disturbance
    return advance_plants(
        theta, omega, rack, rack_omega, t_hap, t_mr_out, load, driver_torque, target_angle, c
    )


@njit_parallel
def run_sbw(
    cfg: np.ndarray,
    inputs: np.ndarray,
    state: np.ndarray,
    grid_kph: np.ndarray,
    a_table: np.ndarray,
    b_table: np.ndarray,
    model_scalars: np.ndarray,
    gammas: np.ndarray,
    ef: np.ndarray,
    effd: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """Run a batch of whole-vehicle scenarios at 1 kHz.

    Parameters
    ----------
    cfg
        ``(n, N_CFG)`` configuration rows.
    inputs
        ``(n, m, N_IN)`` per-sample inputs (``I_*``).
    state
        ``(n, N_KSTATE)`` state at the start of the call (:func:`init_state`),
        advanced in place: consecutive calls continue the same runs.
    grid_kph, a_table, b_table, model_scalars
        Steering model (``SteeringModelTable.grid`` and
        ``[F_sen, θ_limit, k_0]``).
    gammas, ef, effd
        γ candidates and, per scenario, ``(n, len(gammas))`` tables of
        ``E_F(γ)`` and effective-damping factors, or ``(n, 2 len(gammas))``
        holding the tables before and after a hand-wheel sensor switch
        (``C_HW_FROM``) side by side.
    out
        ``(n, m, N_OUT)`` outputs, written in place.  The motor torques
        (``O_TMOT``, ``O_RK_TM``) are those delivered, after the actuator
        faults; ``O_TF`` and ``O_TADD`` are the parts of the command.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` view of the state column ``K_CALL_DIVERGED``: the sample
        index (within this call) at which a scenario diverged, or -1.  A
        diverged scenario stays stopped in later calls and repeats its last
        output row.
    """
    n = inputs.shape[0]
    for s in prange(n):  # scenarios are independent: one per core
        run_scenario(
            s, cfg, inputs, state, grid_kph, a_table, b_table, model_scalars, gammas, ef, effd,
            out,
        )  # fmt: skip
    return state[:, K_CALL_DIVERGED]


@njit_borrowed
def run_scenario(
    s: int,
    cfg: np.ndarray,
    inputs: np.ndarray,
    state: np.ndarray,
    grid_kph: np.ndarray,
    a_table: np.ndarray,
    b_table: np.ndarray,
    model_scalars: np.ndarray,
    gammas: np.ndarray,
    ef: np.ndarray,
    effd: np.ndarray,
    out: np.ndarray,
) -> None:
    """Advance scenario ``s`` of :func:`run_sbw` over the call's samples (arguments there).

    Compiled without reference counting (:func:`sbw_eval.stack.jit.njit_borrowed`):
    every array here is a view of an argument that the caller holds for the
    whole call, so the 1 kHz loop makes no atomic reference-count updates (each
    is an opaque call that spills the live floating-point registers).
    """
    m = inputs.shape[1]
    f_sen, limit, k0 = model_scalars[0], model_scalars[1], model_scalars[2]
    c = cfg[s]
    st = state[s]
    st[K_CALL_DIVERGED] = -1.0
    # views of the state: estimator, vehicle, ρ, workspace
    rho = st[K_RHO_D : K_RHO_K + 1]
    rho_raw = st[K_WS_RHO_RAW : K_WS_RHO_RAW + 3]
    upd = st[K_WS_UPD : K_WS_UPD + 7]
    plant_sensor = st[K_WS_PLANT_SENSOR : K_WS_PLANT_SENSOR + 4]
    h_row = st[K_WS_H : K_WS_H + 4]
    kwork = st[K_WS_KWORK : K_WS_KWORK + 24].reshape((6, 4))
    vout = st[K_WS_VOUT : K_WS_VOUT + 8]
    veh = st[K_VEH : K_VEH + N_VEH_STATE]
    x = st[K_X : K_X + 4]
    p_cov = st[K_P : K_P + 16].reshape((4, 4))
    pf_state = st[K_PF : K_PF + N_PREFILTER]
    ld = c[C_LD : C_LD + N_DYNAMICS]
    ld_est = st[K_LD_EST : K_LD_EST + N_DYNAMICS_STATE]
    align = st[K_ALIGN : K_ALIGN + 2]
    ld_true = st[K_LD_TRUE : K_LD_TRUE + N_DYNAMICS_STATE]
    a = st[K_WS_A : K_WS_A + N_STIFF]
    b = st[K_WS_B : K_WS_B + N_DAMP]
    sig = st[K_WS_SIG : K_WS_SIG + N_SIG]
    signal_constants(sig, f_sen, c[C_T], st[K_A_SUM], st[K_B_SUM])
    xc = st[K_CTRL_X : K_CTRL_X + MAX_STATE]
    p_ctrl = c[C_CTRL_P : C_CTRL_P + MAX_PARAMS]
    gains = c[C_SMC : C_SMC + 10]
    veh_p = c[C_VEH : C_VEH + N_VEH]
    act_p = c[C_ACT_P : C_ACT_P + N_ACT_PARAMS]
    act_x = st[K_ACT : K_ACT + N_ACT_STATE]
    act_kind = int(c[C_ACT_KIND])
    base = c[C_BASE_BM : C_BASE_BM + 4]
    q = c[C_Q : C_Q + 4]
    lower = c[C_EST_LOWER : C_EST_LOWER + 4]
    uses_update = c[C_CTRL_UPDATE] > 0.5 and c[C_UPD_HOLD] < 0.5
    exc_min, exc_pole = c[C_EXC_MIN], c[C_EXC_POLE]
    update_every = max(1, int(c[C_UPD_EVERY]))
    gamma_rule = int(c[C_UPD_GAMMA_RULE])
    use_inertia = c[C_EST_USE_INERTIA] > 0.5
    t_s = c[C_T]
    inv_t = 1.0 / t_s
    hw_from, rk_from = c[C_HW_FROM], c[C_RK_FROM]
    n_g = gammas.shape[0]
    fixed_on_fitted = not uses_update and c[C_FIX_GAMMA] > 0.0
    pf_pole = c[C_EST_PF_POLE]
    hw_delay = int(c[C_HW_DELAY])
    hw_bias, hw_stuck = c[C_HW_BIAS], c[C_HW_STUCK]
    rk_delay = int(c[C_RK_DELAY])
    rk_bias, rk_stuck = c[C_RK_BIAS], c[C_RK_STUCK]
    rk_gamma = c[C_RK_GAMMA]
    mode = int(c[C_MODE])
    adapt = c[C_RK_ADAPT] > 0.5
    rk_limit = c[C_RK_LIMIT]
    tm_limit = c[C_TM_LIMIT]
    tm_step = c[C_TM_RATE] * t_s  # largest change of the motor torque per sample
    rk_lost = c[C_RK_LOST]
    last_speed = st[K_LAST_SPEED]
    ts_res = c[C_TS_RES]
    inv_ts_res = 1.0 / ts_res
    ts_period = max(1, int(c[C_TS_PERIOD]))
    ts_used = c[C_TS_USED] > 0.5
    ts_held, tsw_prev = st[K_TS_HELD], st[K_TSW_PREV]
    kbar, b_tyre = st[K_KBAR], st[K_B_TYRE]
    plant_sensor[0] = c[C_HW_B]
    plant_sensor[1] = c[C_HW_F]
    # the sensors in use before the first sample of this call (init_state set up
    # sample 0); a switch at any later sample, a call's first included, is made below
    sample = int(st[K_SAMPLE])
    before = max(sample - 1, 0)
    hw_on = switched(hw_from, before)
    rk_on = switched(rk_from, before)
    hw_period = hand_wheel_sensor_now(c, hw_on, plant_sensor)
    delta = plant_sensor[2]
    inv_delta = 1.0 / delta
    ph = phase_start(ef.shape[1], n_g, hw_on)
    ef_now = ef[s, ph : ph + n_g]
    effd_now = effd[s, ph : ph + n_g]
    rk_period, rk_delta = rack_sensor_now(c, rk_on)
    inv_rk_delta = 1.0 / rk_delta
    stick, a_pole = rack_sensor_terms(c, rk_gamma, rk_delta, rk_period, t_s)
    # unpack the scalar state
    theta, omega = st[K_THETA], st[K_OMEGA]
    rack, rack_omega = st[K_RACK], st[K_RACK_OMEGA]
    sen_prev, w_iir = st[K_SEN_PREV], st[K_W_IIR]
    rk_sen_prev, rk_iir, rk_accel = st[K_RK_SEN_PREV], st[K_RK_IIR], st[K_RK_ACCEL]
    ref_rate_prev, ref_accel = st[K_REF_RATE_PREV], st[K_REF_ACCEL]
    k_hat, t_mr_prev, theta0 = st[K_KHAT], st[K_TMR_PREV], st[K_THETA0]
    gamma, m33a, m35, reduced = st[K_GAMMA], st[K_M33A], st[K_M35], st[K_REDUCED]
    hw_age, rk_age, t_hap_prev = int(st[K_HW_AGE]), int(st[K_RK_AGE]), st[K_TMOT_PREV]
    exc_mean, exc_var = st[K_EXC_MEAN], st[K_EXC_VAR]
    band_left, band_gain, band_hold = st[K_BAND_LEFT], c[C_BAND_GAIN], int(c[C_BAND_HOLD])
    tank, peak, tank_frac = st[K_UPD_TANK], st[K_UPD_PEAK], c[C_UPD_TANK_FRACTION]
    fills_only = fill_is_nonnegative(b)  # the fill (U.3) is ≥ 0: a full tank stays full
    stopped = st[K_DIVERGED] >= 0.0
    for k in range(m):
        if stopped:
            for j in range(N_OUT):
                out[s, k, j] = st[K_LAST + j]
            continue
        speed = inputs[s, k, I_SPEED]
        v_kph = 3.6 * speed
        mu = inputs[s, k, I_MU]
        draws = (
            inputs[s, k, I_HW_NOISE], inputs[s, k, I_HW_DROP], inputs[s, k, I_RK_NOISE],
            inputs[s, k, I_RK_DROP],
        )  # fmt: skip
        h = sample + k
        if not hw_on and switched(hw_from, h):  # switch to the degraded hand-wheel sensor
            hw_on = True
            hw_period = hand_wheel_sensor_now(c, True, plant_sensor)
            delta = plant_sensor[2]
            inv_delta = 1.0 / delta
            ph = phase_start(ef.shape[1], n_g, True)
            ef_now = ef[s, ph : ph + n_g]
            effd_now = effd[s, ph : ph + n_g]
            if fixed_on_fitted:  # the fixed design's margins on the sensor now fitted
                fixed_update(
                    c[C_FIX_RHO_D : C_FIX_RHO_K + 1], c[C_FIX_GAMMA], base, plant_sensor,
                    gammas, ef_now, upd,
                )  # fmt: skip
                m33a, m35, reduced = upd[4], upd[5], c[C_FIX_REDUCED]
        if not rk_on and switched(rk_from, h):
            rk_on = True
            rk_period, rk_delta = rack_sensor_now(c, True)
            inv_rk_delta = 1.0 / rk_delta
            stick, a_pole = rack_sensor_terms(c, rk_gamma, rk_delta, rk_period, t_s)
        # --- sense (5.1a), (5.2b), (5.3); rack (4.11), (4.12); with the faults
        sen, w_iir, hw_age, rk_sen, rk_iir, rk_age, rk_accel, ref_rate_prev, ref_accel = (
            sense_step(
                theta, rack, h, draws, st, hw_period, hw_delay, hw_bias, hw_stuck, delta,
                inv_delta, rk_period, rk_delay, rk_bias, rk_stuck, rk_delta, inv_rk_delta,
                t_s, inv_t, gamma, rk_gamma, sen_prev, w_iir, hw_age, rk_sen_prev,
                rk_iir, rk_age, rk_accel, ref_rate_prev, ref_accel,
            )
        )  # fmt: skip
        sen_prev = sen
        rk_sen_prev = rk_sen
        # --- steering model and K̄_r at this speed (3.6), (4.8): only when it changes
        if v_kph != last_speed:
            model_at_speed(v_kph, speed, grid_kph, a_table, b_table, c, st, a, b)
            fills_only = fill_is_nonnegative(b)
            last_speed = v_kph
            kbar, b_tyre = st[K_KBAR], st[K_B_TYRE]
            signal_constants(sig, f_sen, t_s, st[K_A_SUM], st[K_B_SUM])
        # --- road estimator (4.12)-(4.14), rack torque of the previous sample;
        # Y and H pre-filtered alike at every sample; the stiffness column on the
        # load dynamics' rack steer
        theta_d = dynamic_steer_step(ld_est, rk_sen, speed, ld, t_s)
        t_mr_a, theta_a = align_step(align, t_mr_prev, theta_d, a_pole)  # (4.12l)
        y = regression_into(
            h_row, t_mr_a, theta_a, rk_iir, rk_accel, kbar, c[C_EST_INERTIA],
            use_inertia, c[C_EST_DEADBAND], b_tyre, stick,
        )  # fmt: skip
        y = prefilter_into(h_row, y, pf_state, pf_pole)
        exc_mean, exc_var, excitation = excitation_step(exc_mean, exc_var, rk_sen, exc_pole)
        # the load model's band (U.7), (U.8): a motion faster than the model holds for is
        # not information either
        band_left = band_step(band_left, h_row[1], excitation, band_gain, band_hold)
        excited = excitation >= exc_min and band_left == 0.0
        if speed >= c[C_EST_MIN_SPEED] and not excited:
            pass  # no update without information: X̂ and P hold
        elif speed >= c[C_EST_MIN_SPEED]:
            if use_inertia:
                kalman_step_inplace(x, p_cov, h_row, y, q, c[C_EST_R], kwork)
            else:
                # zero inertia column: M_r stays decoupled from the rest (P0, Q
                # diagonal), so the filter is exactly the 3-state one plus a walk
                kalman_step_decoupled(x, p_cov, h_row, y, q, c[C_EST_R])
            project_into(x, lower)  # physical range of M_r, b_r, F_r, Δ_k
        else:
            for j in range(4):
                p_cov[j, j] += q[j]  # (4.13) prediction only
        # --- elastic equilibrium (3.8), (3.10)
        theta0 += t_s * equilibrium_rate(sen, theta0, limit, k0)
        theta0_felt = theta0 * equilibrium_scale(v_kph) if theta0 != 0.0 else 0.0
        # --- parameter update (6.2)-(6.6), its ρ_k change paid from the tank (U.1)-(U.5)
        if uses_update and excited and v_kph >= c[C_UPD_MIN_KPH] and h % update_every == 0:
            limited_ratios(
                rack_part_jit(x[1], c[C_X0 + 1], c[C_EST_SHARE_B]),
                rack_part_jit(x[2], c[C_X0 + 2], c[C_EST_SHARE_F]),
                x[3], c[C_UPD_B], c[C_UPD_F], c[C_UPD_FLOOR], rho_raw,
            )  # (6.3) of the rack's shares (4.12t)  # fmt: skip
            potential = spring_potential(sen, theta0_felt, a)  # (U.1)
            rho_raw[2] = passive_stiffness_target(rho[2], rho_raw[2], potential, tank)  # (U.4)
            update_step(rho_raw, base, plant_sensor, gammas, ef_now, effd_now, upd, gamma_rule)
            if passive_change(rho[2], upd[2], potential, tank):  # else deferred (U.4)
                tank = tank_after_update(tank, rho[2], upd[2], potential, tank_frac * peak)
                for j in range(3):  # element-wise: both are views of the state
                    rho[j] = upd[j]
                gamma = upd[3]
                m33a, m35, reduced = upd[4], upd[5], upd[6]
                peak = max(peak, rho[2] * potential)  # (U.5)
        # the rendered damping and friction fill the tank (U.3); with coefficients ≥ 0 the
        # fill has the sign of ω², so a full tank stays full and its sample is skipped (the
        # same number: the reference loop computes every sample)
        if uses_update and (tank < tank_frac * peak or not fills_only):
            tank = tank_after_sample(
                tank, w_iir, rho[0], rho[1], b, st[K_B_SUM], f_sen, t_s, tank_frac * peak
            )
        # --- command: column-torque sensor, feel controller and rack control
        if ts_used:
            ts_held = torque_sensor_step(h, ts_period, ts_res, inv_ts_res, tsw_prev, ts_held)
        t_cmd, t_f, t_add, t_mr, k_hat = command_step(
            mode, adapt, rk_limit, t_s, sig, a, b, rho, p_ctrl, xc, gains, sen, w_iir,
            theta0_felt, rk_sen, rk_iir, rk_accel, t_mr_prev, ref_accel, k_hat, speed,
            ts_held,
        )  # fmt: skip
        # --- actuate: what the motors deliver
        t_hap, t_mr_out, t_hap_prev = actuate_step(
            act_kind, act_p, act_x, tm_limit, tm_step, rk_lost, h, t_cmd, t_hap_prev, t_mr,
            theta, omega, t_s,
        )  # fmt: skip
        # --- advance: truth vehicle at the current rack steer, then both plants
        out[s, k, O_THETA] = theta
        out[s, k, O_OMEGA] = omega
        out[s, k, O_RK] = rack
        out[s, k, O_RK_OMEGA] = rack_omega
        out[s, k, O_RK_DYN] = dynamic_steer_step(ld_true, rack, speed, ld, t_s)  # truth's column
        disturbance = inputs[s, k, I_RACK_DISTURBANCE]
        theta, omega, rack, rack_omega, t_sw = advance_step(
            c,
            t_s,
            veh_p,
            veh,
            vout,
            inputs[s, k, I_DRIVER_TORQUE],
            inputs[s, k, I_TARGET_ANGLE],
            disturbance,
            theta,
            omega,
            rack,
            rack_omega,
            t_hap,
            t_mr_out,
            speed,
            mu,
        )
        out[s, k, O_SEN] = sen
        out[s, k, O_IIR] = w_iir
        out[s, k, O_TMOT] = t_hap
        out[s, k, O_TF] = t_f
        out[s, k, O_TADD] = t_add
        out[s, k, O_RK_SEN] = rk_sen
        out[s, k, O_RK_TM] = t_mr_out
        out[s, k, O_RK_LOAD] = vout[O_RACK_LOAD]
        out[s, k, O_RK_DIST] = disturbance
        out[s, k, O_KHAT] = k_hat
        out[s, k, O_FYF] = vout[O_FY_FRONT]
        out[s, k, O_MZF] = vout[O_MZ_FRONT]
        out[s, k, O_ALPHA] = vout[VO_ALPHA]
        out[s, k, O_AY_] = vout[O_AY]
        out[s, k, O_YAW] = veh[S_R]
        out[s, k, O_SPEED] = speed
        out[s, k, O_MU] = mu
        out[s, k, O_KBAR] = kbar
        out[s, k, O_EST_B] = rack_part_jit(x[1], c[C_X0 + 1], c[C_EST_SHARE_B])  # (4.12t)
        out[s, k, O_EST_F] = rack_part_jit(x[2], c[C_X0 + 2], c[C_EST_SHARE_F])
        out[s, k, O_EST_K] = x[3]
        out[s, k, O_RHO_D] = rho[0]
        out[s, k, O_RHO_F] = rho[1]
        out[s, k, O_RHO_K] = rho[2]
        out[s, k, O_GAMMA] = gamma
        out[s, k, O_M33A] = m33a
        out[s, k, O_M35] = m35
        out[s, k, O_REDUCED] = reduced
        out[s, k, O_THETA0] = theta0
        out[s, k, O_EXC] = excitation
        out[s, k, O_TSW] = t_sw
        out[s, k, O_UPD_TANK] = tank
        tsw_prev = t_sw
        t_mr_prev = t_mr  # the controllers know their command only
        bad = not (np.isfinite(theta) and np.isfinite(omega) and np.isfinite(rack))
        if bad or abs(theta) > c[C_DIVERGE] or not np.isfinite(x[3]):
            st[K_CALL_DIVERGED] = k
            stopped = True
            st[K_DIVERGED] = sample + k
            for j in range(N_OUT):
                st[K_LAST + j] = out[s, k, j]
    # pack the scalar state
    if not stopped or st[K_CALL_DIVERGED] >= 0:
        st[K_THETA], st[K_OMEGA] = theta, omega
        st[K_RACK], st[K_RACK_OMEGA] = rack, rack_omega
        st[K_SEN_PREV], st[K_W_IIR] = sen_prev, w_iir
        st[K_RK_SEN_PREV], st[K_RK_IIR], st[K_RK_ACCEL] = rk_sen_prev, rk_iir, rk_accel
        st[K_REF_RATE_PREV], st[K_REF_ACCEL] = ref_rate_prev, ref_accel
        st[K_KHAT], st[K_TMR_PREV], st[K_THETA0] = k_hat, t_mr_prev, theta0
        st[K_GAMMA], st[K_M33A], st[K_M35], st[K_REDUCED] = gamma, m33a, m35, reduced
        st[K_SAMPLE] = sample + m
        st[K_TS_HELD], st[K_TSW_PREV] = ts_held, tsw_prev
        st[K_HW_AGE], st[K_RK_AGE], st[K_TMOT_PREV] = hw_age, rk_age, t_hap_prev
        st[K_EXC_MEAN], st[K_EXC_VAR] = exc_mean, exc_var
        st[K_UPD_TANK], st[K_UPD_PEAK] = tank, peak
        st[K_BAND_LEFT] = band_left
        if m > 0 and st[K_CALL_DIVERGED] < 0:
            for j in range(N_OUT):
                st[K_LAST + j] = out[s, m - 1, j]


run_sbw_serial = serial_twin(run_sbw, "run_sbw_serial")
""":func:`run_sbw` compiled single-threaded: for one scenario per call (the environments)."""


class KernelArrays(NamedTuple):
    """The arrays of one call of :func:`run_sbw`, by name and in its argument order.

    ``run(*arrays)`` calls a kernel (:attr:`Kernel.run`, :attr:`Kernel.run_serial`);
    the compiled signature stays positional (numba types each array once per
    call either way).  Shapes and meanings: :func:`run_sbw`.
    """

    cfg: np.ndarray
    inputs: np.ndarray
    state: np.ndarray
    grid_kph: np.ndarray
    a_table: np.ndarray
    b_table: np.ndarray
    model_scalars: np.ndarray
    gammas: np.ndarray
    ef: np.ndarray
    effd: np.ndarray
    out: np.ndarray

    def init(self, theta_init_rad: np.ndarray, speed0_mps: np.ndarray | None = None) -> None:
        """Write the initial state (:func:`init_state`) for initial angles [rad].

        ``speed0_mps`` is each scenario's speed at the first sample [m/s]; by
        default the first sample's speed input.
        """
        if speed0_mps is None:
            speed0_mps = self.inputs[:, 0, I_SPEED].copy()
        init_state(
            self.cfg, theta_init_rad, speed0_mps, self.gammas, self.ef, self.effd, self.state
        )

    def select(self, rows: np.ndarray) -> KernelArrays:
        """The arrays of the scenarios ``rows``: contiguous copies, a new output array."""
        return self._replace(
            cfg=np.ascontiguousarray(self.cfg[rows]),
            inputs=np.ascontiguousarray(self.inputs[rows]),
            state=np.ascontiguousarray(self.state[rows]),
            ef=np.ascontiguousarray(self.ef[rows]),
            effd=np.ascontiguousarray(self.effd[rows]),
            out=np.zeros((rows.size, *self.out.shape[1:])),
        )


@dataclass(frozen=True)
class Kernel:
    """The kernel's entry points for one feel controller.

    Attributes
    ----------
    run, run_serial
        :func:`run_sbw` and :func:`run_sbw_serial` calling the controller's step.
    command
        :func:`command_step` calling it (the reference loop's command).
    compiled
        Whether the controller's step, and so the kernel, is compiled.
    """

    run: Any
    run_serial: Any
    command: Any
    compiled: bool


BUILT_IN_KERNEL = Kernel(run_sbw, run_sbw_serial, command_step, True)
"""The kernel of the built-in controllers (cached on disk)."""
_KERNELS: dict[tuple[int, int, str], tuple[Any, Kernel]] = {}


def _rebind(func: Any, namespace: dict[str, Any], name: str, compile_with: Any) -> Any:
    """A copy of a kernel function whose globals are ``namespace`` (compiled or plain)."""
    py = getattr(func, "py_func", func)
    copy = types.FunctionType(py.__code__, namespace, name, py.__defaults__, py.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = py.__doc__
    copy.__module__ = py.__module__
    return compile_with(copy) if compile_with is not None else copy


def njit_nocache(func: Any) -> Any:
    """Numba's ``njit`` as :func:`sbw_eval.stack.jit.njit`, without the disk cache."""
    return numba.njit(fastmath={"contract"})(func)


def njit_counted_nocache(func: Any) -> Any:
    """:func:`njit_nocache` with reference counting on even when its caller has it off.

    A plug-in's step may allocate: the adapter calling it sets NRT explicitly,
    so the step (which inherits its caller's setting) is compiled with it.
    """
    return numba.njit(fastmath={"contract"}, **WITH_NRT)(func)


def njit_borrowed_nocache(func: Any) -> Any:
    """:func:`sbw_eval.stack.jit.njit_borrowed` without the disk cache."""
    return numba.njit(fastmath={"contract"}, **NO_NRT)(func)


def kernel_for(controller: FeelController) -> Kernel:
    """The kernel of a feel controller: the built-in one, or a copy bound to a plug-in.

    A compiled plug-in (``controller.step`` a numba dispatcher) gets a copy of
    :func:`command_step` and :func:`run_sbw` whose global ``feel_step`` is an
    adapter calling the step; numba compiles it on first use (once per
    controller and process: closures over a user's function are not cached
    on disk) and calls the step as a compiled function (the built-ins' steps
    are inlined by numba; the plug-in's call is left to LLVM).  The copy of
    :func:`run_scenario` runs without reference counting as the built-in one
    does; the adapter turns it on again, so a step that allocates still compiles.
    A plain-Python step gets the same source uncompiled (the inner steps stay
    compiled): the same numbers, slowly.

    A plug-in is contained (:mod:`sbw_eval.stack.controllers.plugin`): a
    compiled step is recompiled with bounds checking and its return type
    checked before the kernel is built; the adapter hands it ``x`` as a view
    of exactly ``state_size`` entries and rejects a non-finite output; every
    entry point turns what the step raises into one line naming the plug-in
    and checks that the state cells after ``x`` stayed untouched.  Both
    ``run`` and ``run_serial`` are the single-threaded compilation: numba
    drops an exception raised inside a ``prange`` loop, so a plug-in's
    failure would pass unseen in the threaded one.

    Raises
    ------
    ParameterError
        The compiled step does not compile for the kernel's arrays or does
        not return three numbers.
    """
    if controller.name in BUILT_INS and BUILT_INS[controller.name] is controller:
        return BUILT_IN_KERNEL
    key = (id(controller.step), controller.state_size, controller.name)
    hit = _KERNELS.get(key)
    if hit is not None and hit[0] is controller.step:
        return hit[1]
    n_x = controller.state_size
    if controller.compiled:
        step = checked_compiled_step(controller.name, controller.step)

        def adapter(
            mode: int, sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray,
            p: np.ndarray, x: np.ndarray,
        ) -> tuple[float, float, float]:  # fmt: skip
            t, t_model, t_spring = step(sig, a, b, rho, p, x[:n_x])
            t, t_model, t_spring = float(t), float(t_model), float(t_spring)
            if not (np.isfinite(t) and np.isfinite(t_model) and np.isfinite(t_spring)):
                raise StepOutputError("returned a non-finite value (NaN or inf)")
            return t, t_model, t_spring

    else:
        py_step = controller.step

        def adapter(
            mode: int, sig: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray,
            p: np.ndarray, x: np.ndarray,
        ) -> tuple[float, float, float]:  # fmt: skip
            return check_step_output(py_step(sig, a, b, rho, p, x[:n_x]))

    namespace = dict(globals())
    tag = f"{controller.name}".replace(".", "_").replace(":", "__").replace("-", "_")
    if controller.compiled:
        namespace["feel_step"] = njit_counted_nocache(adapter)
        namespace["command_step"] = _rebind(
            command_step, namespace, f"command_step__{tag}", njit_nocache
        )
        namespace["run_scenario"] = _rebind(
            run_scenario, namespace, f"run_scenario__{tag}", njit_borrowed_nocache
        )
        serial = _rebind(run_sbw, namespace, f"run_sbw_serial__{tag}", njit_nocache)
    else:
        namespace["feel_step"] = adapter
        namespace["command_step"] = _rebind(command_step, namespace, f"command_step__{tag}", None)
        namespace["run_scenario"] = _rebind(run_scenario, namespace, f"run_scenario__{tag}", None)
        serial = _rebind(run_sbw, namespace, f"run_sbw__{tag}", None)
    name = controller.name
    run = guard_kernel_entry(name, serial, n_x, MAX_STATE, lambda args: args[2][:, K_CTRL_X:])
    command = guard_kernel_entry(
        name, namespace["command_step"], n_x, MAX_STATE, lambda args: args[9]
    )
    kernel = Kernel(run, run, command, controller.compiled)
    _KERNELS[key] = (controller.step, kernel)
    return kernel
