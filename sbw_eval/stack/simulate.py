"""One closed-loop simulation API for the whole SBW vehicle, compiled or reference.

:func:`simulate` runs one scenario — hand wheel, feel controller, rack, tyres,
road — at 1 kHz for a given driver input, friction along the path and speed,
and returns a time-history table (pandas) with every signal an engineer would
plot.  :func:`simulate_batch` runs many scenarios in one call of the compiled
kernel (:func:`sbw_eval.stack.kernel.run_sbw`).  :func:`run_reference` runs
the same scenario through a Python loop with the filterpy estimator and the
reference passivity analysis (with the same energy tank of the passive update,
(U.1)–(U.5) of :mod:`sbw_eval.stack.update`): it is the reference the kernel is
tested against.

Controllers (:mod:`sbw_eval.stack.controllers`): ``proposed`` (6.9 with the
update), ``proposed-no-update`` (ρ = 1), ``rack-force`` and ``position-error``
(the baselines of 7.3), ``torque-feedback-smc`` and ``admittance`` (chapter 1),
or a user's plug-in by import path.  Hand-wheel actuators
(:mod:`sbw_eval.stack.actuators`): ``direct``, ``geared``, ``mr-damper``.

The configuration :class:`SbwConfig` is defined in :mod:`sbw_eval.stack.config`
and re-exported here.  Sensor and actuator faults (:mod:`sbw_eval.stack.faults`)
are part of it (:attr:`SbwConfig.faults`); their noise and dropout draws are
made here, before the run, from the faults' seed.  :func:`run_reference`
runs the nominal sensors and motors only and rejects any fault.

The ground-truth stiffness ratio (SPEC 3.5) is added after the run from the
noise-free rack load (:func:`sbw_eval.stack.truth.windowed_stiffness_ratio`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.errors import ParameterError
from sbw_eval.stack import kernel as K
from sbw_eval.stack.actuators import N_ACT_PARAMS, N_ACT_STATE
from sbw_eval.stack.config import DRY_CALIBRATED as DRY_CALIBRATED  # re-exported, as below
from sbw_eval.stack.config import TYRE_DAMPING_SPEEDS_KPH as TYRE_DAMPING_SPEEDS_KPH
from sbw_eval.stack.config import SbwConfig as SbwConfig
from sbw_eval.stack.config import default_load_model as default_load_model
from sbw_eval.stack.estimator import RoadEstimate, RoadEstimator
from sbw_eval.stack.faults import Faults
from sbw_eval.stack.lateral_load import (
    N_DYNAMICS,
    N_DYNAMICS_STATE,
    dynamic_steer_step,
    lateral_stiffness,
)
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import (
    LOW_SPEED_KPH,
    N_DAMP,
    N_STIFF,
    ArtificialSteeringModel,
    RenderingCoefficients,
    SteeringModelTable,
    equilibrium_rate,
    equilibrium_scale,
)
from sbw_eval.stack.truth import windowed_stiffness_ratio
from sbw_eval.stack.update import (
    limited_ratios,
    passive_change,
    passive_stiffness_target,
    reference_update,
    spring_potential,
    tank_after_sample,
    tank_after_update,
)
from sbw_eval.validation import finite_array, in_range

LOG = logging.getLogger("sbw_eval")
"""The project's logger; the update's reductions are reported on it."""
MU_MAX = 1.5
"""Largest accepted friction coefficient [-] (racing tyres on a dry track)."""


@dataclass(frozen=True, kw_only=True)
class SbwInputs:
    """Per-sample inputs of one run (constants are broadcast).

    Attributes
    ----------
    duration_s
        Simulated time [s].
    driver_torque_nm
        Driver torque on the hand wheel [N·m].
    target_angle_rad
        Angle the driver's arm impedance pulls towards [rad].
    speed_mps
        Vehicle speed [m/s], ≥ 0.
    mu
        Friction under the front axle [-], in (0, ``MU_MAX``].
    rack_disturbance_nm
        Road disturbance torque on the rack (curb, gravel) [N·m].
    theta_init_rad
        Initial hand-wheel angle [rad].
    """

    duration_s: float
    driver_torque_nm: float | np.ndarray = 0.0
    target_angle_rad: float | np.ndarray = 0.0
    speed_mps: float | np.ndarray = 20.0
    mu: float | np.ndarray = 0.85
    rack_disturbance_nm: float | np.ndarray = 0.0
    theta_init_rad: float = 0.0

    def array(
        self, sample_time_s: float, faults: Faults | None = None, episode_seed: int | None = None
    ) -> np.ndarray:
        """Validated ``(m, N_IN)`` input array; errors name the field.

        The fault columns (``K.FAULT_INPUTS``) hold the noise and dropout
        draws of ``faults`` (:meth:`sbw_eval.stack.faults.Faults.sequences`
        with ``episode_seed``), zeros without.
        """
        in_range("duration_s", self.duration_s, 0.0, 24 * 3600.0, low_open=True)
        in_range("theta_init_rad", self.theta_init_rad, -10.0, 10.0)
        m = round(self.duration_s / sample_time_s)
        if m < 1:
            raise ParameterError("duration_s", "must hold at least one sample")
        cols = []
        for name in K.IN_NAMES[: K.N_DRIVER_IN]:
            arr = finite_array(name, getattr(self, name))
            if arr.ndim == 0:
                arr = np.full(m, float(arr))
            if arr.shape != (m,):
                raise ParameterError(
                    name, f"must be a constant or have {m} samples, got shape {arr.shape}"
                )
            cols.append(arr)
        draws = np.zeros((m, len(K.FAULT_INPUTS)))
        if faults is not None and faults.is_random:
            draws = faults.sequences(m, episode_seed)
        out = np.column_stack([*cols, draws])
        if np.any(out[:, K.I_SPEED] < 0):
            raise ParameterError("speed_mps", "must be >= 0")
        mu = out[:, K.I_MU]
        if np.any(mu <= 0) or np.any(mu > MU_MAX):
            raise ParameterError("mu", f"must be in (0, {MU_MAX}]")
        return out


def model_arrays(
    table: SteeringModelTable,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Kernel arrays of a table: grid, ``a`` and ``b`` rows, ``[F_sen, θ_limit, k_0]``."""
    grid, a_full, b_full = table.grid()
    scalars = np.array(
        [
            table.f_sen_per_dps,
            np.deg2rad(table.zero_speed.theta_limit_deg),
            table.zero_speed.k0_per_s,
        ]
    )
    return grid, a_full, b_full, scalars


def _frame(
    out: np.ndarray, inp: np.ndarray, t_s: float, diverged_at: int, cfg: SbwConfig
) -> pd.DataFrame:
    """Time-history table of one run, with the ground truth and the applied command."""
    m = out.shape[0]
    df = pd.DataFrame(out, columns=list(K.OUT_NAMES))
    df.insert(0, "time_s", np.arange(m) * t_s)
    df["target_angle_rad"] = inp[:, K.I_TARGET_ANGLE]
    df["angle_deg"] = np.rad2deg(df["theta_rad"])
    df["true_stiffness_ratio"] = windowed_stiffness_ratio(
        df["time_s"].to_numpy(),
        df["rack_load_nm"].to_numpy(),
        df["rack_steer_dynamic_rad"].to_numpy(),  # the load model's column (load dynamics)
        df["rack_omega_rad_s"].to_numpy(),
        df["kbar_nm_per_rad"].to_numpy(),
    )  # fmt: skip  (window and excitation: the truth module's defaults)
    reduced = int((df["update_reduced"] > 0.5).sum())
    if reduced:
        LOG.warning(
            "%s: no passive γ for the updated model at %d samples; rendered coefficients "
            "were scaled down there (column update_reduced)",
            cfg.controller,
            reduced,
        )
    df["diverged"] = False
    if diverged_at >= 0:
        df.loc[diverged_at:, "diverged"] = True
    df.attrs["controller"] = cfg.controller
    df.attrs["diverged_at_s"] = None if diverged_at < 0 else float(diverged_at * t_s)
    return df


def simulate_batch(configs: list[SbwConfig], inputs: list[SbwInputs]) -> list[pd.DataFrame]:
    """Run many scenarios in one call of the compiled kernel.

    Parameters
    ----------
    configs, inputs
        One configuration and one input set per scenario; every scenario must
        have the same number of samples, sample time and steering table.

    Returns
    -------
    list of pandas.DataFrame
        One time history per scenario (see :func:`simulate`).
    """
    if not configs or len(configs) != len(inputs):
        raise ParameterError("configs", "must be non-empty and match inputs one to one")
    t_s = configs[0].sensor.sample_time_s
    if any(abs(c.sensor.sample_time_s - t_s) > 1e-15 for c in configs):
        raise ParameterError(
            "sensor.sample_time_s", "must be the same for every scenario of a batch"
        )
    table = configs[0].steering_table()
    if any(c.table is not configs[0].table for c in configs):
        raise ParameterError("table", "must be the same for every scenario of a batch")
    arrays = [i.array(t_s, c.faults) for c, i in zip(configs, inputs, strict=True)]
    m = arrays[0].shape[0]
    if any(a.shape[0] != m for a in arrays):
        raise ParameterError("duration_s", "must be the same for every scenario of a batch")
    grid, a_full, b_full, scalars = model_arrays(table)
    ctrls = [c.feel_controller() for c in configs]  # each name resolved once
    cfg = np.vstack([c.config_row(table, ctrl) for c, ctrl in zip(configs, ctrls, strict=True)])
    tables = [c.update_tables() for c in configs]
    gammas = tables[0][0]
    ef = np.vstack([t[1] for t in tables])
    effd = np.vstack([t[2] for t in tables])
    theta0 = np.array([i.theta_init_rad for i in inputs])
    n = len(configs)
    call = K.KernelArrays(
        cfg=cfg, inputs=np.ascontiguousarray(np.stack(arrays)), state=np.zeros((n, K.N_KSTATE)),
        grid_kph=grid, a_table=a_full, b_table=b_full, model_scalars=scalars, gammas=gammas,
        ef=ef, effd=effd, out=np.zeros((n, m, K.N_OUT)),
    )  # fmt: skip
    call.init(theta0)
    out = call.out
    per_row = [K.kernel_for(ctrl) for ctrl in ctrls]
    kernels = {id(k): k for k in per_row}
    if len(kernels) == 1:
        # one scenario: the serial kernel, the one the environments call (one scenario gains
        # nothing from threads, a plug-in's kernels compile on first use, and a process that
        # simulates one scenario and drives an env loads or compiles one loop, not two; the
        # serial and the parallel kernel agree bit for bit)
        run = per_row[0].run_serial if n == 1 else per_row[0].run
        diverged = run(*call)
    else:  # several kernels: one call each over its own rows (rows are independent)
        diverged = np.full(n, -1.0)
        for key, kernel in kernels.items():
            rows = np.array([i for i, k in enumerate(per_row) if id(k) == key])
            sub = call.select(rows)
            diverged[rows] = kernel.run(*sub)
            out[rows] = sub.out
    return [
        _frame(out[i], arrays[i], t_s, int(diverged[i]), configs[i]) for i in range(len(configs))
    ]


def simulate(config: SbwConfig, inputs: SbwInputs) -> pd.DataFrame:
    """Simulate one SBW vehicle at 1 kHz with the compiled kernel.

    Parameters
    ----------
    config
        Vehicle, controller and their parameters.
    inputs
        Driver input, speed, friction along the path and disturbances.

    Returns
    -------
    pandas.DataFrame
        One row per 1 ms sample: time, hand-wheel angle/rate (true and
        sensed), driver, motor, feedforward and virtual-spring torques, rack
        steer (true and sensed), rack motor torque, rack load, tyre force,
        aligning moment, slip angle, lateral acceleration, yaw rate, speed, μ,
        ``K̄_r``, estimates, ρ's, γ, passivity margins, the ground-truth
        stiffness ratio and a ``diverged`` flag.  ``attrs["diverged_at_s"]``
        holds the time of divergence or ``None``.
    """
    return simulate_batch([config], [inputs])[0]


def _reference_ratios_update(
    config: SbwConfig, base: RenderingCoefficients, estimate: RoadEstimate, raw: np.ndarray,
    rho_k: float, potential: float, tank: float,
) -> tuple[np.ndarray, float, float, float, float]:  # fmt: skip
    """The limited ratios (6.3) into ``raw``, ρ_k limited by the tank (U.4), then the update.

    :func:`_reference_update` of the limited ratios.
    """
    u = config.update
    # (6.3)
    limited_ratios(
        estimate.damping_nms_per_rad, estimate.friction_nm, estimate.stiffness_ratio,
        u.nominal_damping_nms_per_rad, u.nominal_friction_nm, u.rho_floor, raw,
    )  # fmt: skip
    raw[2] = passive_stiffness_target(rho_k, raw[2], potential, tank)  # (U.4)
    return _reference_update(config, base, (raw[0], raw[1], raw[2]))


def _reference_update(
    config: SbwConfig, base: RenderingCoefficients, rho_raw: tuple[float, float, float]
) -> tuple[np.ndarray, float, float, float, float]:
    """The reference update (``select_gamma``): ``ρ``, γ, both margins, the reduced flag."""
    rho_t, g, m33a, m35, red = reference_update(
        rho_raw, base, config.plant, config.sensor, config.bounds, config.update.gamma_rule
    )
    return np.array(rho_t), g, m33a, m35, float(red)


def _reference_state(
    config: SbwConfig, row: np.ndarray, inp: np.ndarray, theta_init_rad: float
) -> np.ndarray:
    """The kernel's own state row for the reference loop (:func:`sbw_eval.stack.kernel.init_state`).

    Initial values, the controller's state and the workspace of the shared
    steps (the delay buffers stay unused: no faults here).
    """
    gammas, ef, effd = config.update_tables()
    st = np.zeros((1, K.N_KSTATE))
    K.init_state(
        row[None, :], np.array([theta_init_rad]), inp[:1, K.I_SPEED].copy(), gammas,
        ef[None, :], effd[None, :], st,
    )  # fmt: skip
    return st[0]


def _reference_paid_update(
    config: SbwConfig, base: Any, e: Any, raw: np.ndarray, rho_arr: np.ndarray, sen: float,
    theta0_felt: float, a: np.ndarray, tank: float, capacity: float,
) -> tuple[float, Any, float] | None:  # fmt: skip
    """One update of the reference loop, its ρ_k change paid from the tank (U.1)–(U.4).

    Returns the tank after the change, the new ``(ρ, γ, 5.33a, 5.35, reduced)``
    and the spring's potential ``V`` [J], or ``None`` when the tank cannot pay
    the change (the update deferred, the last set held).
    """
    pot = spring_potential(sen, theta0_felt, a)  # (U.1)
    new = _reference_ratios_update(config, base, e, raw, rho_arr[2], pot, tank)
    if not passive_change(rho_arr[2], new[0][2], pot, tank):
        return None
    return tank_after_update(tank, rho_arr[2], new[0][2], pot, capacity), new, pot  # (U.4)


def _nominal_rack_sensor(config: SbwConfig) -> SensorParams:
    """The rack angle sensor without faults: its stick band and lag alignment (4.12s, l)."""
    rk = config.rack
    return SensorParams(
        resolution_rad=rk.resolution_rad,
        sample_time_s=config.sensor.sample_time_s,
        iir_gamma=rk.iir_gamma,
    )


def run_reference(config: SbwConfig, inputs: SbwInputs) -> pd.DataFrame:
    """The same run through a Python loop: filterpy estimator, reference update.

    Uses the same per-sample functions as the kernel for the plants, sensors,
    feel and rack commands and the vehicle; the estimator is
    :class:`sbw_eval.stack.estimator.RoadEstimator` (filterpy) and the update
    is :func:`sbw_eval.stack.update.reference_update` (``select_gamma``).
    Slow by design: it is the reference the kernel is tested against.

    Raises
    ------
    ParameterError
        ``config.faults`` is not nominal: the reference loop runs the nominal
        sensors and motors only (the faults are tested on the kernel alone).
    """
    if not config.faults.is_nominal:
        raise ParameterError("faults", "the reference loop runs the nominal sensors only")
    table = config.steering_table()
    t_s = config.sensor.sample_time_s
    inp = inputs.array(t_s)
    m = inp.shape[0]
    ctrl = config.feel_controller()
    c = config.config_row(table, ctrl)
    grid, a_full, b_full, scalars = model_arrays(table)
    f_sen, limit, k0 = scalars
    lm = config.lateral_load()
    est = RoadEstimator(config.estimator, lm, sensor=_nominal_rack_sensor(config))
    base = ArtificialSteeringModel(table).linearize(LOW_SPEED_KPH)
    rho, gamma, m33a, m35, reduced = _reference_update(config, base, (1.0, 1.0, 1.0))
    kernel = K.kernel_for(ctrl)
    st = _reference_state(config, c, inp, inputs.theta_init_rad)
    a, b = st[K.K_WS_A : K.K_WS_A + N_STIFF], st[K.K_WS_B : K.K_WS_B + N_DAMP]
    sig, xc = st[K.K_WS_SIG : K.K_WS_SIG + K.N_SIG], st[K.K_CTRL_X : K.K_CTRL_X + K.MAX_STATE]
    p_ctrl, gains = c[K.C_CTRL_P : K.C_CTRL_P + K.MAX_PARAMS], c[K.C_SMC : K.C_SMC + 10]
    veh_p = c[K.C_VEH : K.C_VEH + K.N_VEH]
    act_p = c[K.C_ACT_P : K.C_ACT_P + N_ACT_PARAMS]
    act_x = st[K.K_ACT : K.K_ACT + N_ACT_STATE]
    theta, omega, rack, rack_omega = st[K.K_THETA], 0.0, st[K.K_RACK], 0.0
    sen_prev, rk_sen_prev = st[K.K_SEN_PREV], st[K.K_RK_SEN_PREV]
    w_iir = rk_iir = rk_accel = ref_rate_prev = ref_accel = 0.0
    hw_age, rk_age, k_hat = 0, 0, st[K.K_KHAT]
    t_mr_prev = t_hap_prev = theta0 = 0.0
    veh, vout, out = np.zeros(K.N_VEH_STATE), np.zeros(8), np.zeros((m, K.N_OUT))
    ld = c[K.C_LD : K.C_LD + N_DYNAMICS]
    ld_true = st[K.K_LD_TRUE : K.K_LD_TRUE + N_DYNAMICS_STATE].copy()  # init_state's
    diverged_at, u, update_every = -1, config.update, int(c[K.C_UPD_EVERY])
    delta, rk_delta = c[K.C_HW_DELTA], c[K.C_RK_DELTA]
    raw, rho_arr = np.ones(3), np.array(rho, dtype=float)
    ts_res, ts_period = c[K.C_TS_RES], max(1, int(c[K.C_TS_PERIOD]))
    ts_held, tsw_prev, tank, peak, frac = 0.0, 0.0, 0.0, 0.0, u.tank_fraction
    for k in range(m):
        row = inp[k]
        speed = float(row[K.I_SPEED])
        v_kph = 3.6 * speed
        mu = float(row[K.I_MU])
        sen, w_iir, hw_age, rk_sen, rk_iir, rk_age, rk_accel, ref_rate_prev, ref_accel = (
            K.sense_step(
                theta, rack, k, tuple(row[list(K.FAULT_INPUTS)]), st, 1, 0, 0.0, -1.0, delta,
                1.0 / delta, 1, 0, 0.0, -1.0,
                rk_delta, 1.0 / rk_delta, t_s, 1.0 / t_s, gamma, c[K.C_RK_GAMMA], sen_prev,
                w_iir, hw_age, rk_sen_prev, rk_iir, rk_age, rk_accel, ref_rate_prev, ref_accel,
            )
        )  # fmt: skip
        sen_prev, rk_sen_prev = sen, rk_sen
        kbar = float(lateral_stiffness(speed, lm.a1_m2, lm.a2_s2, lm.a3_kgm2))
        e = est.update(t_mr_prev, rk_sen, rk_iir, rk_accel, speed)
        excited = e.excitation_rad >= config.estimator.excitation_threshold_rad and e.in_band
        K.model_at_speed(v_kph, speed, grid, a_full, b_full, c, st, a, b)  # every sample here
        K.signal_constants(sig, f_sen, t_s, st[K.K_A_SUM], st[K.K_B_SUM])
        theta0 += t_s * equilibrium_rate(sen, theta0, limit, k0)
        theta0_felt = theta0 * equilibrium_scale(v_kph) if theta0 != 0.0 else 0.0
        # held without excitation, and for a rack loop judged unstable; ρ_k paid (U.1)-(U.5)
        updates = ctrl.uses_update and not u.hold
        if updates and excited and v_kph >= u.min_speed_kph and k % update_every == 0:
            applied = _reference_paid_update(config, base, e, raw, rho_arr, sen, theta0_felt, a,
                                             tank, frac * peak)  # fmt: skip
            if applied is not None:  # else deferred (U.4)
                tank, (rho, gamma, m33a, m35, reduced), pot = applied
                rho_arr[:] = rho
                peak = max(peak, rho_arr[2] * pot)  # (U.5)
        if updates:  # (U.3)
            tank = tank_after_sample(tank, w_iir, rho_arr[0], rho_arr[1], b, st[K.K_B_SUM], f_sen,
                                     t_s, frac * peak)  # fmt: skip
        if ctrl.uses_torque_sensor:
            ts_held = K.torque_sensor_step(k, ts_period, ts_res, 1.0 / ts_res, tsw_prev, ts_held)
        t_cmd, t_f, t_add, t_mr, k_hat = kernel.command(
            int(c[K.C_MODE]), ctrl.adapts_rack_stiffness, c[K.C_RK_LIMIT], t_s, sig, a, b,
            rho_arr, p_ctrl, xc, gains, sen, w_iir, theta0_felt, rk_sen, rk_iir, rk_accel,
            t_mr_prev, ref_accel, k_hat, speed, ts_held,
        )  # fmt: skip
        t_hap, t_mr_out, t_hap_prev = K.actuate_step(
            int(c[K.C_ACT_KIND]), act_p, act_x, c[K.C_TM_LIMIT], c[K.C_TM_RATE] * t_s,
            c[K.C_RK_LOST], k, t_cmd, t_hap_prev, t_mr, theta, omega, t_s,
        )  # fmt: skip
        out[k, [K.O_THETA, K.O_OMEGA, K.O_RK, K.O_RK_OMEGA]] = theta, omega, rack, rack_omega
        out[k, K.O_RK_DYN] = dynamic_steer_step(ld_true, rack, speed, ld, t_s)  # truth's column
        theta, omega, rack, rack_omega, t_sw = K.advance_step(
            c, t_s, veh_p, veh, vout, row[K.I_DRIVER_TORQUE], row[K.I_TARGET_ANGLE],
            row[K.I_RACK_DISTURBANCE], theta, omega, rack, rack_omega, t_hap, t_mr_out, speed, mu,
        )  # fmt: skip
        values: dict[int, Any] = {
            K.O_SEN: sen, K.O_IIR: w_iir, K.O_TMOT: t_hap, K.O_TF: t_f, K.O_TADD: t_add,
            K.O_RK_SEN: rk_sen, K.O_RK_TM: t_mr_out,
            K.O_RK_LOAD: vout[K.O_RACK_LOAD], K.O_RK_DIST: row[K.I_RACK_DISTURBANCE],
            K.O_KHAT: k_hat, K.O_FYF: vout[K.O_FY_FRONT], K.O_MZF: vout[K.O_MZ_FRONT],
            K.O_ALPHA: vout[K.VO_ALPHA], K.O_AY_: vout[K.O_AY], K.O_YAW: veh[K.S_R],
            K.O_SPEED: speed, K.O_MU: mu, K.O_KBAR: kbar, K.O_EST_B: e.damping_nms_per_rad,
            K.O_EST_F: e.friction_nm, K.O_EST_K: e.stiffness_ratio, K.O_RHO_D: rho_arr[0],
            K.O_RHO_F: rho_arr[1], K.O_RHO_K: rho_arr[2], K.O_GAMMA: gamma, K.O_M33A: m33a,
            K.O_M35: m35, K.O_REDUCED: reduced, K.O_THETA0: theta0, K.O_TSW: t_sw,
            K.O_EXC: e.excitation_rad, K.O_UPD_TANK: tank,
        }  # fmt: skip
        for j, v in values.items():
            out[k, j] = v
        t_mr_prev, tsw_prev = t_mr, t_sw
        if not (np.isfinite(theta) and np.isfinite(rack)) or abs(theta) > config.diverge_rad:
            diverged_at = k
            out[k + 1 :] = out[k]
            break
    return _frame(out, inp, t_s, diverged_at, config)
