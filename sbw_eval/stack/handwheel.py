"""The 1 kHz hand-wheel loop: plant + sensor chain + feel controller, compiled.

One call advances a batch of independent scenarios over many samples.  Each
scenario is a row of a float configuration array (columns ``C_*``); the
controller of a row is one of

* ``MODE_LINEAR``: the rendering model (5.5) through the sensor chain,
* ``MODE_MODEL_RENDERED``: the artificial model by feedforward impedance
  control (6.2) through the sensor chain (the real system),
* ``MODE_MODEL_CONTINUOUS``: the artificial model evaluated on the true,
  continuous state at every sub-step (the target the rendering tries to
  reproduce).

Outputs are written at the sample instants ``hT`` (state before the sample's
integration).  A row whose angle leaves ``±C_DIVERGE`` or turns non-finite is
stopped: the remaining samples hold the last finite values, and the index of
the divergence is returned.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from sbw_eval.errors import ParameterError
from sbw_eval.stack.control import feedforward_torque, rendering_torque
from sbw_eval.stack.jit import njit
from sbw_eval.stack.plant import HandWheelParams, plant_substep
from sbw_eval.stack.sensors import SensorParams, fd_velocity, iir_lowpass, quantize
from sbw_eval.stack.steering_model import (
    N_DAMP,
    N_STIFF,
    RenderingCoefficients,
    SteeringModelTable,
    damping_torque,
    equilibrium_rate,
    equilibrium_scale,
    friction_torque,
    interp_coefficients,
    load_table,
    stiffness_torque,
)
from sbw_eval.validation import finite_array, in_range, positive

MODE_LINEAR = 0
MODE_MODEL_RENDERED = 1
MODE_MODEL_CONTINUOUS = 2
MODES = {
    "linear": MODE_LINEAR,
    "rendered": MODE_MODEL_RENDERED,
    "continuous": MODE_MODEL_CONTINUOUS,
}

(C_MODE, C_J, C_B, C_F, C_SUB, C_DELTA, C_T, C_GAMMA, C_BM, C_FM, C_KF, C_KM,
 C_RHO_D, C_RHO_F, C_RHO_K, C_DIVERGE) = range(16)  # fmt: skip
N_CFG = 16

OUT_THETA, OUT_OMEGA, OUT_SEN, OUT_IIR, OUT_TMOT, OUT_THETA0 = range(6)
N_OUT = 6
OUT_NAMES = (
    "theta_rad",
    "omega_rad_s",
    "theta_sen_rad",
    "omega_iir_rad_s",
    "motor_torque_nm",
    "theta0_rad",
)


@njit
def run_handwheel(
    cfg: np.ndarray,
    theta_init: np.ndarray,
    driver_torque: np.ndarray,
    speed_kph: np.ndarray,
    grid_kph: np.ndarray,
    a_table: np.ndarray,
    b_table: np.ndarray,
    model_scalars: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """Run a batch of hand-wheel scenarios at the controller rate.

    Parameters
    ----------
    cfg
        ``(n, N_CFG)`` configuration rows (columns ``C_*``).
    theta_init
        ``(n,)`` initial angles [rad]; the wheel starts at rest, held there
        long enough for the sensor history to be steady.
    driver_torque
        ``(n, m)`` driver torque ``T_sw`` per sample [N·m], held over the sample.
    speed_kph
        ``(n, m)`` vehicle speed per sample [km/h].
    grid_kph, a_table, b_table
        Steering-model grid with the zero-speed set first (``SteeringModelTable.grid``).
    model_scalars
        ``[F_sen (1/(deg/s)), θ_limit (rad), k_0 (1/s)]``.
    out
        ``(n, m, N_OUT)`` output array, written in place.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` int64: sample index of divergence, or -1.
    """
    n, m = driver_torque.shape
    diverged_at = -np.ones(n, dtype=np.int64)
    a = np.empty(N_STIFF)
    b = np.empty(N_DAMP)
    f_sen = model_scalars[0]
    limit = model_scalars[1]
    k0 = model_scalars[2]
    for s in range(n):
        mode = int(cfg[s, C_MODE])
        inertia = cfg[s, C_J]
        damping = cfg[s, C_B]
        friction = cfg[s, C_F]
        substeps = int(cfg[s, C_SUB])
        delta = cfg[s, C_DELTA]
        t_s = cfg[s, C_T]
        gamma = cfg[s, C_GAMMA]
        h = t_s / substeps
        theta = theta_init[s]
        omega = 0.0
        sen_prev = quantize(theta, delta)
        w_iir = 0.0
        theta0 = 0.0
        last_speed = -1.0
        stopped = False
        for k in range(m):
            if stopped:
                for j in range(N_OUT):
                    out[s, k, j] = out[s, k - 1, j]
                continue
            v = speed_kph[s, k]
            if mode != MODE_LINEAR and v != last_speed:
                interp_coefficients(v, grid_kph, a_table, a)
                interp_coefficients(v, grid_kph, b_table, b)
                last_speed = v
            sen = quantize(theta, delta)  # (5.1a)
            w_iir = iir_lowpass(w_iir, fd_velocity(sen, sen_prev, t_s), gamma)  # (5.2b), (5.3)
            sen_prev = sen
            fade = equilibrium_scale(v)  # (3.10)
            if mode == MODE_LINEAR:
                t_mot = rendering_torque(
                    w_iir, sen, cfg[s, C_BM], cfg[s, C_FM], cfg[s, C_KF], cfg[s, C_KM]
                )
            elif mode == MODE_MODEL_RENDERED:
                theta0 += t_s * equilibrium_rate(sen, theta0, limit, k0)  # (3.8)
                t_mot = feedforward_torque(
                    sen, w_iir, theta0 * fade, a, b, f_sen,
                    cfg[s, C_RHO_D], cfg[s, C_RHO_F], cfg[s, C_RHO_K],
                )  # fmt: skip
            else:
                theta0 += t_s * equilibrium_rate(theta, theta0, limit, k0)  # (3.8)
                t_mot = 0.0
            out[s, k, OUT_THETA] = theta
            out[s, k, OUT_OMEGA] = omega
            out[s, k, OUT_SEN] = sen
            out[s, k, OUT_IIR] = w_iir
            out[s, k, OUT_THETA0] = theta0
            t_sw = driver_torque[s, k]
            t_mot_mean = 0.0
            for _ in range(substeps):
                if mode == MODE_MODEL_CONTINUOUS:
                    t_mot = (
                        damping_torque(omega, b)
                        + friction_torque(omega, b, f_sen)
                        + stiffness_torque(theta, theta0 * fade, a)
                    )  # (3.11) on the true state
                t_mot_mean += t_mot / substeps
                theta, omega = plant_substep(
                    theta, omega, t_sw - t_mot, inertia, damping, friction, h
                )  # (2.2)
            out[s, k, OUT_TMOT] = t_mot_mean
            if not (np.isfinite(theta) and np.isfinite(omega)) or abs(theta) > cfg[s, C_DIVERGE]:
                diverged_at[s] = k
                stopped = True
    return diverged_at


@dataclass(frozen=True, kw_only=True)
class HandWheelScenario:
    """One hand-wheel run for :func:`simulate_handwheel`.

    Attributes
    ----------
    mode
        ``"linear"`` (5.5), ``"rendered"`` (6.2) or ``"continuous"`` (3.11 on
        the true state).
    theta_init_rad
        Initial angle [rad], wheel at rest.
    driver_torque_nm
        Driver torque per sample [N·m], or a constant.
    speed_kph
        Vehicle speed [km/h], constant or per sample (modes using the model).
    duration_s
        Simulated time [s].
    rendering
        ``B_m, F_m, k_f, K_m`` for ``mode="linear"``.
    rho
        ``(ρ_d, ρ_f, ρ_k)`` for ``mode="rendered"``.
    plant, sensor
        Plant and sensor parameters.
    diverge_rad
        Angle beyond which the run counts as diverged [rad].
    """

    mode: str
    theta_init_rad: float = 0.0
    driver_torque_nm: float | np.ndarray = 0.0
    speed_kph: float | np.ndarray = 0.0
    duration_s: float = 5.0
    rendering: RenderingCoefficients | None = None
    rho: tuple[float, float, float] = (1.0, 1.0, 1.0)
    plant: HandWheelParams = field(default_factory=HandWheelParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    diverge_rad: float = 3.0 * np.pi

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ParameterError("mode", f"must be one of {sorted(MODES)}, got {self.mode!r}")
        in_range("theta_init_rad", self.theta_init_rad, -10 * np.pi, 10 * np.pi)
        in_range("duration_s", self.duration_s, 0.0, 3600.0, low_open=True)
        positive("diverge_rad", self.diverge_rad)
        if self.mode == "linear" and self.rendering is None:
            raise ParameterError("rendering", "is required for mode='linear'")
        for name, r in zip(("rho_d", "rho_f", "rho_k"), self.rho, strict=True):
            in_range(name, r, 0.0, 1.0)

    @property
    def n_samples(self) -> int:
        """Number of controller samples."""
        return round(self.duration_s / self.sensor.sample_time_s)

    def config_row(self) -> np.ndarray:
        """Return this scenario as a configuration row of :func:`run_handwheel`."""
        row = np.zeros(N_CFG)
        row[C_MODE] = MODES[self.mode]
        row[C_J] = self.plant.inertia_kgm2
        row[C_B] = self.plant.damping_nms_per_rad
        row[C_F] = self.plant.friction_nm
        row[C_SUB] = self.plant.substeps
        row[C_DELTA] = self.sensor.resolution_rad
        row[C_T] = self.sensor.sample_time_s
        row[C_GAMMA] = self.sensor.iir_gamma
        if self.rendering is not None:
            r = self.rendering
            row[[C_BM, C_FM, C_KF, C_KM]] = (r.b_m, r.f_m, r.k_f, r.k_m)
        row[[C_RHO_D, C_RHO_F, C_RHO_K]] = self.rho
        row[C_DIVERGE] = self.diverge_rad
        return row

    def per_sample(self, name: str, value: float | np.ndarray, low: float) -> np.ndarray:
        """Broadcast a constant or check a per-sample series."""
        m = self.n_samples
        arr = finite_array(name, value)
        if arr.ndim == 0:
            arr = np.full(m, float(arr))
        if arr.shape != (m,):
            raise ParameterError(name, f"must be a constant or have {m} samples, got {arr.shape}")
        if np.any(arr < low):
            raise ParameterError(name, f"must be >= {low:g}")
        return arr


@dataclass(frozen=True)
class HandWheelRun:
    """Time history of one hand-wheel run.

    Attributes
    ----------
    time_s
        Sample instants [s].
    signals
        Dict of arrays named as ``OUT_NAMES`` plus ``driver_torque_nm``.
    diverged_at_s
        Time of divergence [s], or ``None``.
    """

    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    diverged_at_s: float | None

    def to_pandas(self) -> pd.DataFrame:
        """The run as a table, one row per sample, units in the column names."""
        return pd.DataFrame({"time_s": self.time_s, **self.signals})


def simulate_handwheel(
    scenarios: list[HandWheelScenario], table: SteeringModelTable | None = None
) -> list[HandWheelRun]:
    """Run hand-wheel scenarios as one batch of the compiled kernel.

    Parameters
    ----------
    scenarios
        The runs; all must have the same number of samples.
    table
        Steering-model table for the model modes; the shipped one by default.

    Returns
    -------
    list of HandWheelRun
        One time history per scenario.
    """
    if not scenarios:
        raise ParameterError("scenarios", "must hold at least one scenario")
    m = scenarios[0].n_samples
    if any(sc.n_samples != m for sc in scenarios):
        raise ParameterError("scenarios", "must all have the same number of samples")
    if table is None and all(sc.mode == "linear" for sc in scenarios):
        grid = np.array([0.0, 10.0])
        a_full, b_full = np.zeros((2, N_STIFF)), np.zeros((2, N_DAMP))
        scalars = np.array([1.0, 1.0, 0.0])
    else:
        if table is None:
            table = load_table()
        grid, a_full, b_full = table.grid()
        scalars = np.array(
            [
                table.f_sen_per_dps,
                np.deg2rad(table.zero_speed.theta_limit_deg),
                table.zero_speed.k0_per_s,
            ]
        )
    cfg = np.vstack([sc.config_row() for sc in scenarios])
    theta0 = np.array([sc.theta_init_rad for sc in scenarios])
    torque = np.vstack(
        [sc.per_sample("driver_torque_nm", sc.driver_torque_nm, -np.inf) for sc in scenarios]
    )
    speed = np.vstack([sc.per_sample("speed_kph", sc.speed_kph, 0.0) for sc in scenarios])
    out = np.zeros((len(scenarios), m, N_OUT))
    diverged = run_handwheel(cfg, theta0, torque, speed, grid, a_full, b_full, scalars, out)
    runs = []
    for i, sc in enumerate(scenarios):
        t = np.arange(m) * sc.sensor.sample_time_s
        sig = {name: out[i, :, j].copy() for j, name in enumerate(OUT_NAMES)}
        sig["driver_torque_nm"] = torque[i].copy()
        sig["speed_kph"] = speed[i].copy()
        d = int(diverged[i])
        runs.append(HandWheelRun(t, sig, None if d < 0 else float(t[d])))
    return runs
