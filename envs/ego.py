"""The SBW ego vehicle as the environments use it: one compiled kernel run.

Every environment of this package (own road, highway-env traffic, SUMO)
embeds the same object: :class:`SbwEgo` holds the explicit state of one
scenario of :func:`sbw_eval.stack.kernel.run_sbw`, advances it by one driver
decision (``samples_per_step`` samples at 1 kHz, driver torque held) given the
speed and the friction under the front axle per sample, and turns its last
output row into the observation and ``info`` entries the environments share.
The environments own the road: where the car is on it, which μ it is on and
what traffic is around.

Faults (:attr:`sbw_eval.stack.simulate.SbwConfig.faults`) act as in
:func:`sbw_eval.stack.simulate.simulate`: the update is told the degraded
hand-wheel sensor, and the noise and dropout draws are drawn decision by
decision from one stream per episode (:meth:`sbw_eval.stack.faults.Faults.stream`),
so an episode sees the same draws as a :func:`~sbw_eval.stack.simulate.simulate`
run with the same seeds.

The kernel's input, output and state arrays are allocated once with the
ego and reused by every decision of every episode; what a decision still
allocates is small (the observation and the copy of the last output row it
hands out, a few scratch vectors of the compiled glue) (an env may write the
friction per sample straight into :attr:`SbwEgo.mu_column`).  The
per-decision glue shared by the environments (:func:`front_axle_arc_m`,
:func:`observation_vector`, the running truth) is compiled without
fast-math (:func:`exact_njit`) so that it gives NumPy's numbers.

Frame: the kernel's vehicle frame is ISO (x forward, y left, ψ counter-
clockwise).  Environments whose world uses another convention (highway-env's
y points down) convert at their edge.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

import numba
import numpy as np

from envs.observation import (
    N_OBS,
    OBS_ANGLE,
    OBS_CURV_0,
    OBS_CURV_1,
    OBS_CURV_2,
    OBS_HEADING,
    OBS_HIGH,
    OBS_LAT_ACC,
    OBS_LOW,
    OBS_MOTOR_TORQUE,
    OBS_OFFSET,
    OBS_RATE,
    OBS_SPEED,
    OBS_YAW_RATE,
    action_to_torque,
)
from sbw_eval.errors import ParameterError
from sbw_eval.stack import kernel as K
from sbw_eval.stack.estimator import prefilter_into, prefilter_pole_of
from sbw_eval.stack.faults import FaultStream
from sbw_eval.stack.jit import njit
from sbw_eval.stack.simulate import SbwConfig, model_arrays
from sbw_eval.stack.truth import (
    DEFAULT_MIN_EXCITATION_RAD,
    DEFAULT_PREFILTER_HZ,
    DEFAULT_SIGN_DEADBAND_RAD_S,
    DEFAULT_STICK_BAND_RAD_S,
    DEFAULT_WINDOW_S,
    MAX_CONDITION,
    N_REGRESSORS,
)
from sbw_eval.stack.vehicle import S_PSI, S_VY, S_X, S_Y
from sbw_eval.validation import in_range, positive_int

DEFAULT_HAND_DAMPING_NMS_PER_RAD = 0.3
"""Passive damping of hands on the wheel [N·m·s/rad] (see :class:`SbwEgo`)."""

_F = TypeVar("_F", bound=Callable[..., Any])


def exact_njit(func: _F) -> _F:
    """Compile per-decision environment glue with numba, cached, *without* fast-math.

    The glue (front-axle place, μ lookup, projection, observation) must give
    the very numbers the NumPy code it replaced gave, so unlike the 1 kHz
    kernel (:func:`sbw_eval.stack.jit.njit`, which lets ``a*b + c`` fuse)
    no floating-point contraction is allowed here.  ``NUMBA_DISABLE_JIT=1``
    runs the plain functions.
    """
    return numba.njit(cache=True)(func)  # type: ignore[return-value]


@exact_njit
def front_axle_arc_m(
    s_front0_m: float, speeds_mps: np.ndarray, sample_time_s: float, out: np.ndarray
) -> None:
    """Arc length of the front axle at the start of each sample of a decision [m].

    The one front-axle helper of the three environments: the axle starts
    the decision at ``s_front0_m`` and moves along its path at the sample's
    speed, ``s_k = s_0 + T Σ_{j<k} v_j`` (a running sum, as ``numpy.cumsum``
    adds), written into ``out`` (the length of ``speeds_mps``).
    """
    travel = 0.0
    for k in range(speeds_mps.shape[0]):
        out[k] = s_front0_m + travel * sample_time_s
        travel += speeds_mps[k]


@exact_njit
def observation_vector(
    last: np.ndarray,
    speed_mps: float,
    offset_m: float,
    heading_error_rad: float,
    curv_0: float,
    curv_1: float,
    curv_2: float,
    low: np.ndarray,
    high: np.ndarray,
    obs: np.ndarray,
) -> None:
    """The shared observation (:mod:`envs.observation`), clipped, written into ``obs``.

    ``last`` is the kernel's last output row; ``low``/``high`` the bounds
    as ``float64``; ``obs`` a ``float32`` array of ``N_OBS``.  Clipping keeps
    NaN, as ``numpy.clip`` does.
    """
    vals = np.empty(N_OBS)
    vals[OBS_ANGLE] = last[K.O_THETA]
    vals[OBS_RATE] = last[K.O_OMEGA]
    vals[OBS_SPEED] = speed_mps
    vals[OBS_YAW_RATE] = last[K.O_YAW]
    vals[OBS_OFFSET] = offset_m
    vals[OBS_HEADING] = heading_error_rad
    vals[OBS_CURV_0] = curv_0
    vals[OBS_CURV_1] = curv_1
    vals[OBS_CURV_2] = curv_2
    vals[OBS_MOTOR_TORQUE] = last[K.O_TMOT]
    vals[OBS_LAT_ACC] = last[K.O_AY_]
    for i in range(N_OBS):
        v = vals[i]
        if v < low[i]:
            v = low[i]
        elif v > high[i]:
            v = high[i]
        obs[i] = v


OBS_LOW64 = OBS_LOW.astype(np.float64)
"""The observation's lower bounds as ``float64`` (for :func:`observation_vector`)."""
OBS_HIGH64 = OBS_HIGH.astype(np.float64)
"""The observation's upper bounds as ``float64``."""


@njit
def _regression_sums(
    load: np.ndarray,
    theta: np.ndarray,
    omega: np.ndarray,
    kbar: np.ndarray,
    deadband: float,
    stick_band: float,
    pole: float,
    pf: np.ndarray,
    a: np.ndarray,
    c: np.ndarray,
) -> float:
    """Normal-equation sums ``HᵀH``, ``Hᵀy`` and ``Σθ²`` of ``H = [ω, sgn ω, K̄ θ]``.

    As :func:`sbw_eval.stack.truth.windowed_stiffness_ratio` builds its rows:
    the sign with the estimator's dead band, a sample with ``|ω|`` below
    ``stick_band`` a zero row (4.12s) (its ``θ²`` still counts), then the
    row and the load through the estimator's pre-filter
    (:func:`sbw_eval.stack.estimator.prefilter_into`, pole ``pole``, its
    state ``pf`` (8,) carried from call to call; 0 passes them through).
    ``a`` (3×3) and ``c`` (3) are written in place.
    """
    a[:, :] = 0.0
    c[:] = 0.0
    theta2 = 0.0
    h = np.empty(3)
    for k in range(load.shape[0]):
        w = omega[k]
        theta2 += theta[k] * theta[k]
        y = load[k]
        if abs(w) < stick_band:  # (4.12s) a stuck rack adds a zero row
            h[0] = h[1] = h[2] = y = 0.0
        else:
            h[0] = w
            h[1] = 1.0 if w > deadband else (-1.0 if w < -deadband else 0.0)
            h[2] = kbar[k] * theta[k]
        y = prefilter_into(h, y, pf, pole)
        for i in range(3):
            c[i] += h[i] * y
            for j in range(3):
                a[i, j] += h[i] * h[j]
    return theta2


N_PREFILTER_TRUTH = 2 * (N_REGRESSORS + 1)
"""Pre-filter state of the running truth: two sections for each column and the load."""


class RunningTruth:
    """Windowed least-squares truth of the stiffness ratio, updated step by step.

    Same regression as :func:`sbw_eval.stack.truth.windowed_stiffness_ratio`
    (``[ω, sgn ω, K̄ θ]`` against the noise-free rack load over a trailing
    window), kept as running normal-equation sums over a ring buffer of the
    steps' contributions (the window is a whole number of steps).  Each
    :meth:`add` is one compiled call (:func:`_truth_add`) that also solves
    for the ratio once the window is full.

    Parameters
    ----------
    window_steps
        Window length in driver decisions.
    min_excitation_rad
        RMS rack angle below which the ratio is not identifiable [rad].
    sample_time_s
        The kernel's sample time [s] (the pre-filter's pole).
    prefilter_hz
        Corner of the rows' pre-filter [Hz]; the truth's default, 0: none.
    """

    def __init__(
        self,
        window_steps: int,
        min_excitation_rad: float = DEFAULT_MIN_EXCITATION_RAD,
        *,
        sample_time_s: float = 1e-3,
        prefilter_hz: float = DEFAULT_PREFILTER_HZ,
    ) -> None:
        self.window_steps = window_steps
        self.min_excitation = min_excitation_rad
        pole = prefilter_pole_of(prefilter_hz, sample_time_s)
        self._pf = np.zeros(N_PREFILTER_TRUTH)  # the pre-filter starts at rest
        # one row per step held (the newest is added before the oldest leaves):
        # HᵀH (9), Hᵀy (3), Σθ², samples
        self._ring = np.zeros((window_steps + 1, _T_ROW))
        # the running sums of the same, then the ratio (NaN: not identifiable),
        # the oldest row and the rows held
        self._acc = np.zeros(_T_ROW + 3)
        self._acc[_T_RATIO] = np.nan
        self._params = np.array(
            [
                float(window_steps), min_excitation_rad, MAX_CONDITION,
                DEFAULT_SIGN_DEADBAND_RAD_S, DEFAULT_STICK_BAND_RAD_S, pole,
            ]
        )  # fmt: skip

    @property
    def a(self) -> np.ndarray:
        """``HᵀH`` over the window (3×3, a copy)."""
        return self._acc[:9].reshape(3, 3).copy()

    @property
    def c(self) -> np.ndarray:
        """``Hᵀy`` over the window (a copy)."""
        return self._acc[9:12].copy()

    @property
    def theta2(self) -> float:
        """Σθ² over the window [rad²]."""
        return float(self._acc[_T_THETA2])

    @property
    def count(self) -> int:
        """Samples in the window."""
        return int(self._acc[_T_COUNT])

    def add(self, out: np.ndarray) -> None:
        """Add one decision's kernel outputs ``(samples, N_OUT)`` (rack load, angle, rate, K̄)."""
        _truth_add(out, self._ring, self._acc, self._params, self._pf)

    def value(self) -> float | None:
        """The ratio over the window, or ``None`` while it is not identifiable."""
        ratio = self._acc[_T_RATIO]
        return None if math.isnan(ratio) else float(ratio)


_T_THETA2, _T_COUNT = 12, 13
_T_ROW = 14
_T_RATIO, _T_OLDEST, _T_HELD = 14, 15, 16


@exact_njit
def _truth_add(
    out: np.ndarray, ring: np.ndarray, acc: np.ndarray, params: np.ndarray, pf: np.ndarray
) -> None:
    """One step of :class:`RunningTruth`: add the part, drop the oldest, solve when full.

    The sums are updated in the order of the former ``deque`` version (add
    the newest, then subtract the oldest), so they are the same numbers.
    """
    window_steps = int(params[0])
    slots = ring.shape[0]
    a_new = np.empty((3, 3))
    c_new = np.empty(3)
    t2_new = _regression_sums(
        out[:, K.O_RK_LOAD], out[:, K.O_RK_DYN], out[:, K.O_RK_OMEGA], out[:, K.O_KBAR], params[3],
        params[4], params[5], pf, a_new, c_new,
    )  # fmt: skip
    oldest, held = int(acc[_T_OLDEST]), int(acc[_T_HELD])
    row = ring[(oldest + held) % slots]
    for i in range(3):
        for j in range(3):
            row[3 * i + j] = a_new[i, j]
        row[9 + i] = c_new[i]
    row[_T_THETA2] = t2_new
    row[_T_COUNT] = out.shape[0]
    for i in range(_T_ROW):
        acc[i] += row[i]
    held += 1
    if held > window_steps:
        first = ring[oldest]
        for i in range(_T_ROW):
            acc[i] -= first[i]
        oldest = (oldest + 1) % slots
        held -= 1
    acc[_T_OLDEST], acc[_T_HELD] = oldest, held
    acc[_T_RATIO] = np.nan
    if held < window_steps:
        return
    if np.sqrt(max(acc[_T_THETA2], 0.0) / acc[_T_COUNT]) < params[1]:
        return
    acc[_T_RATIO] = _solve_ratio(acc[:9].reshape(3, 3), acc[9:12], params[2])


_JACOBI_SWEEPS = 30
"""Most cyclic Jacobi sweeps of :func:`_symmetric_eigenvalues_3` (a 3×3 needs 4-6)."""
_EPS = float(np.finfo(np.float64).eps)
"""The float64 machine epsilon [-]."""


@exact_njit
def _symmetric_eigenvalues_3(b: np.ndarray, eig: np.ndarray) -> None:
    """Eigenvalues of the symmetric 3×3 ``b`` by cyclic Jacobi rotations, into ``eig``.

    Plain loops instead of LAPACK's ``dsyevd`` (what ``numpy.linalg.eigvalsh``
    calls): no LAPACK to compile or to differ between machines.  Each
    rotation zeroes one off-diagonal element (Rutishauser's form,
    ``t = sgn θ / (|θ| + √(θ² + 1))``, ``θ = (b_qq − b_pp) / 2 b_pq``); the
    sweeps stop when every off-diagonal element is below the rounding of
    its diagonal pair, which for a positive definite matrix with a unit
    diagonal gives the small eigenvalues to a relative accuracy of about
    ``ε · cond`` (Demmel and Veselić), as good as LAPACK's.  ``b`` is
    left untouched.
    """
    w = b.copy()
    eps = _EPS
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for k in range(3):  # the pairs (0, 1), (0, 2), (1, 2)
            p, q = k // 2, 1 + (k + 1) // 2
            apq = w[p, q]
            if apq == 0.0 or abs(apq) <= eps * np.sqrt(abs(w[p, p] * w[q, q])):
                w[p, q] = w[q, p] = 0.0
                continue
            rotated = True
            theta = (w[q, q] - w[p, p]) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta
            else:
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            w[p, p] -= t * apq
            w[q, q] += t * apq
            w[p, q] = w[q, p] = 0.0
            r = 3 - p - q
            arp, arq = w[r, p], w[r, q]
            w[r, p] = w[p, r] = c * arp - s * arq
            w[r, q] = w[q, r] = s * arp + c * arq
        if not rotated:
            break
    for i in range(3):
        eig[i] = w[i, i]


@exact_njit
def _solve_3(a: np.ndarray, c: np.ndarray, x: np.ndarray) -> None:
    """``x`` of ``a x = c`` (3×3) by Gaussian elimination with partial pivoting.

    The algorithm of LAPACK's ``dgesv`` (what ``numpy.linalg.solve``
    calls), written out for 3×3: the results agree with it to rounding
    (a few ulps times the condition number).  ``a`` and ``c`` are left
    untouched; a zero pivot gives inf/NaN, as a singular ``a`` does.
    """
    m = a.copy()
    y = c.copy()
    for k in range(2):
        piv = k
        for i in range(k + 1, 3):
            if abs(m[i, k]) > abs(m[piv, k]):
                piv = i
        if piv != k:
            for j in range(3):
                m[k, j], m[piv, j] = m[piv, j], m[k, j]
            y[k], y[piv] = y[piv], y[k]
        for i in range(k + 1, 3):
            f = m[i, k] / m[k, k]
            for j in range(k + 1, 3):
                m[i, j] -= f * m[k, j]
            y[i] -= f * y[k]
    for i in range(2, -1, -1):
        acc = y[i]
        for j in range(i + 1, 3):
            acc -= m[i, j] * x[j]
        x[i] = acc / m[i, i]


@exact_njit
def _solve_ratio(a: np.ndarray, c: np.ndarray, max_condition: float) -> float:
    """Third unknown of ``a x = c``, or NaN when the scaled ``a`` is worse than ``max_condition``.

    ``a`` is symmetric positive semi-definite, so its 2-norm condition number
    is the ratio of its extreme eigenvalues (what ``numpy.linalg.cond``
    returns), taken after scaling rows and columns to a unit diagonal.  The
    eigenvalues (:func:`_symmetric_eigenvalues_3`) and the solve
    (:func:`_solve_3`) are written out for 3×3 rather than taken from
    LAPACK (numba's LAPACK bindings cost seconds of compile in every fresh
    clone and their results depend on the BLAS kernel the machine picks).
    """
    scaled = np.empty((3, 3))
    d = np.empty(3)
    for i in range(3):
        d[i] = np.sqrt(max(a[i, i], 1e-300))
    for i in range(3):
        for j in range(3):
            scaled[i, j] = a[i, j] / (d[i] * d[j])
    eig = np.empty(3)
    _symmetric_eigenvalues_3(scaled, eig)
    lo = hi = abs(eig[0])
    for i in range(1, 3):
        lo, hi = min(lo, abs(eig[i])), max(hi, abs(eig[i]))
    if lo <= 0.0 or hi / lo > max_condition:
        return np.nan
    x = np.empty(3)
    _solve_3(a, c, x)
    return x[2]


_STATE_TO_OUT = (
    (K.O_RHO_D, K.K_RHO_D),
    (K.O_RHO_F, K.K_RHO_F),
    (K.O_RHO_K, K.K_RHO_K),
    (K.O_GAMMA, K.K_GAMMA),
    (K.O_M33A, K.K_M33A),
    (K.O_M35, K.K_M35),
)


class SbwEgo:
    """One SBW vehicle advanced decision by decision by the compiled kernel.

    Parameters
    ----------
    config
        SBW vehicle and controller.  Its arm fields are replaced: the agent
        supplies the driver torque, and the hands' passive damping below is
        the only impedance the kernel adds.
    decision_hz
        Driver decisions per second; must divide the 1 kHz sample rate.
    max_torque_nm
        Torque of action +1 [N·m], 0 … 50.
    hand_damping_nms_per_rad
        Passive damping of the driver's hands on the wheel [N·m·s/rad], 0 … 5,
        applied at every 1 ms sub-step (``T_sw = T_action − B_hand θ̇``).
    controller
        Feel controller replacing ``config.controller``: a built-in name or the
        import path ``"package.module:Name"`` of a
        :class:`sbw_eval.stack.controllers.FeelController`; ``None`` keeps it.
    actuator
        Hand-wheel actuator replacing ``config.actuator`` (``"direct"``,
        ``"geared"``, ``"mr-damper"``); ``None`` keeps it.

    Notes
    -----
    Why the hands' damping lives in the kernel: the agent's torque is held
    over a decision (20 ms at 50 Hz) while the hand wheel's own time
    constants are milliseconds (inertia 0.0019 kg·m²).  An arm impedance
    evaluated only once per decision is a sampled-data loop on that plant:
    damping ``B`` held for ``Δt`` is unstable above ``B = 2 J / Δt``
    (0.19 N·m·s/rad at 50 Hz), and a stiffness of 6 N·m/rad already puts
    ``ω_n Δt`` above 1.  Real hands damp the wheel continuously; with that
    damping inside the 1 kHz loop the wheel answers a held torque as a
    first-order lag and the agent's slower corrections stay stable.  Set it
    to 0 for hands-off runs.
    """

    def __init__(
        self,
        config: SbwConfig | None = None,
        decision_hz: int = 50,
        max_torque_nm: float = 8.0,
        hand_damping_nms_per_rad: float = DEFAULT_HAND_DAMPING_NMS_PER_RAD,
        controller: str | None = None,
        actuator: str | None = None,
    ) -> None:
        base = config if config is not None else SbwConfig()
        if controller is not None:  # a built-in name or "package.module:Name"
            base = replace(base, controller=controller)
        if actuator is not None:
            base = replace(base, actuator=actuator)
        self.hand_damping_nms_per_rad = in_range(
            "hand_damping_nms_per_rad", hand_damping_nms_per_rad, 0.0, 5.0
        )
        self.config = replace(
            base,
            arm_stiffness_nm_per_rad=0.0,
            arm_damping_nms_per_rad=self.hand_damping_nms_per_rad,
        )
        hz = positive_int("decision_hz", decision_hz, 1, 1000)
        self.sample_time_s = t_s = self.config.sensor.sample_time_s
        self.samples_per_step = round(1.0 / (hz * t_s))
        if abs(self.samples_per_step * hz * t_s - 1.0) > 1e-9:
            raise ParameterError("decision_hz", f"must divide {round(1 / t_s)} samples per second")
        self.dt_s = self.samples_per_step * t_s
        self.max_torque_nm = in_range("max_torque_nm", max_torque_nm, 0.0, 50.0, low_open=True)
        table = self.config.steering_table()
        grid, a_table, b_table, scalars = model_arrays(table)
        ctrl = self.config.feel_controller()  # resolved once
        self._run = K.kernel_for(ctrl).run_serial
        gammas, ef, effd = self.config.update_tables()
        self._fault_stream: FaultStream | None = None
        self._arrays = K.KernelArrays(
            cfg=self.config.config_row(table, ctrl)[None, :],
            inputs=np.zeros((1, self.samples_per_step, K.N_IN)),
            state=np.zeros((1, K.N_KSTATE)), grid_kph=grid, a_table=a_table, b_table=b_table,
            model_scalars=scalars, gammas=gammas, ef=ef[None, :], effd=effd[None, :],
            out=np.zeros((1, self.samples_per_step, K.N_OUT)),
        )  # fmt: skip
        """The arrays of the kernel's call, one scenario, allocated once and reused."""
        arrays = self._arrays
        self._inputs0, self._out0, self._state0 = arrays.inputs[0], arrays.out[0], arrays.state[0]
        self._last_row = self._out0[-1]  # views, made once
        self._torque_column = self._inputs0[:, K.I_DRIVER_TORQUE]
        self._mu_column = self._inputs0[:, K.I_MU]
        self._speed_column = self._inputs0[:, K.I_SPEED]
        self._vehicle_state = self._state0[K.K_VEH : K.K_VEH + K.N_VEH_STATE]
        self._disturbed = False
        self.last = np.zeros(K.N_OUT)
        self.truth = RunningTruth(max(1, round(DEFAULT_WINDOW_S / self.dt_s)), sample_time_s=t_s)
        self.steps = 0
        self.offsets_s = t_s * np.arange(self.samples_per_step)
        """Time of each sample of a decision after its start [s]."""

    # ------------------------------------------------------------------ state
    def set_hand_damping(self, damping_nms_per_rad: float) -> None:
        """Change the hands' passive damping [N·m·s/rad] (0 for a hands-off driver)."""
        value = in_range("hand_damping_nms_per_rad", damping_nms_per_rad, 0.0, 5.0)
        self.hand_damping_nms_per_rad = value
        self.config = replace(self.config, arm_damping_nms_per_rad=value)
        self._arrays.cfg[0, K.C_ARM_B] = value

    def reset(
        self,
        *,
        speed_mps: float,
        mu: float,
        x_m: float = 0.0,
        y_m: float = 0.0,
        psi_rad: float = 0.0,
        theta_init_rad: float = 0.0,
        seed: int | None = None,
    ) -> None:
        """Wheel held at rest at ``theta_init_rad``, car at the given pose and speed.

        Parameters
        ----------
        speed_mps
            Speed at the first sample [m/s].
        mu
            Friction under the front axle at the start (reported until the
            first step).
        x_m, y_m, psi_rad
            Pose in the ISO world frame [m, m, rad].
        theta_init_rad
            Initial hand-wheel angle [rad].
        seed
            Episode seed of the sensor-fault noise and dropout draws, combined
            with ``config.faults.seed``; ``None`` continues the previous
            episode's draws (the first episode starts from ``faults.seed``).
            Unused without noise or dropouts.
        """
        faults = self.config.faults
        if not faults.is_random:
            self._fault_stream = None
        elif seed is not None or self._fault_stream is None:
            self._fault_stream = faults.stream(seed)
        self._arrays.init(np.array([theta_init_rad]), np.array([speed_mps]))
        st = self._state0
        st[K.K_VEH + S_X] = x_m
        st[K.K_VEH + S_Y] = y_m
        st[K.K_VEH + S_PSI] = psi_rad
        self.last = np.zeros(K.N_OUT)
        self.last[K.O_THETA] = theta_init_rad
        self.last[K.O_SPEED] = speed_mps
        self.last[K.O_MU] = mu
        self.last[K.O_EST_K] = st[K.K_EST_STIFFNESS_RATIO]
        for o_col, k_col in _STATE_TO_OUT:
            self.last[o_col] = st[k_col]
        self.truth = RunningTruth(self.truth.window_steps, sample_time_s=self.sample_time_s)
        self.steps = 0

    def torque_from_action(self, action: Any) -> float:
        """Driver torque [N·m] of a normalised action; rejects bad actions.

        Raises
        ------
        ParameterError
            The action is not a finite float of shape ``(1,)`` (or a scalar).
        """
        return action_to_torque(action, self.max_torque_nm)

    def advance(
        self,
        torque_nm: float,
        speed_mps: np.ndarray | float | None,
        mu: np.ndarray | float | None,
        disturbance_nm: np.ndarray | float = 0.0,
    ) -> bool:
        """Run one decision of the kernel; returns whether the wheel diverged.

        The kernel's input, output and state arrays are allocated once, with
        the ego, and reused by every decision.

        Parameters
        ----------
        torque_nm
            Driver torque held over the decision [N·m].
        speed_mps
            Speed per sample (or one value) [m/s], or ``None`` when the
            caller has written it into :attr:`speed_column`.
        mu
            Friction under the front axle per sample (or one value), or
            ``None`` when the caller has written it into :attr:`mu_column`.
        disturbance_nm
            Rack disturbance torque per sample (or one value) [N·m].
        """
        inp = self._inputs0
        self._torque_column[:] = torque_nm
        if speed_mps is not None:
            self._speed_column[:] = speed_mps
        if mu is not None:
            self._mu_column[:] = mu
        zero = type(disturbance_nm) is float and disturbance_nm == 0.0
        if self._disturbed or not zero:  # the column holds zeros while nothing disturbs
            inp[:, K.I_RACK_DISTURBANCE] = disturbance_nm
            self._disturbed = not zero
        if self._fault_stream is not None:
            inp[:, K.I_HW_NOISE : K.I_RK_DROP + 1] = self._fault_stream.draw(self.samples_per_step)
        diverged = self._run(*self._arrays)
        self.last = self._last_row.copy()
        self.truth.add(self._out0)
        self.steps += 1
        return bool(diverged[0] >= 0 or self._state0[K.K_DIVERGED] >= 0)

    @property
    def mu_column(self) -> np.ndarray:
        """The kernel's friction input of the next decision, one value per sample (a view)."""
        return self._mu_column

    @property
    def speed_column(self) -> np.ndarray:
        """The kernel's speed input of the next decision, one value per sample [m/s] (a view)."""
        return self._speed_column

    @property
    def vehicle_state(self) -> np.ndarray:
        """The truth vehicle's state now, columns ``S_*`` of :mod:`sbw_eval.stack.vehicle` (a view).

        ``[S_X]``, ``[S_Y]``, ``[S_PSI]`` are :attr:`pose`; read-only for callers.
        """
        return self._vehicle_state

    # ------------------------------------------------------------------ views
    @property
    def out(self) -> np.ndarray:
        """Outputs of the last decision, ``(samples_per_step, N_OUT)`` (``K.O_*``)."""
        return self._out0

    @property
    def sample_index(self) -> int:
        """Samples run since ``reset``."""
        return self.steps * self.samples_per_step

    @property
    def time_s(self) -> float:
        """Simulated time since ``reset`` [s]."""
        return self.steps * self.dt_s

    @property
    def diverged(self) -> bool:
        """Whether the hand wheel has diverged (the kernel stopped this run)."""
        return bool(self._state0[K.K_DIVERGED] >= 0)

    @property
    def diverged_at_sample(self) -> int | None:
        """Sample (since ``reset``) at which the wheel diverged, or ``None``."""
        at = self._state0[K.K_DIVERGED]
        return None if at < 0 else int(at)

    @property
    def pose(self) -> tuple[float, float, float]:
        """``(x [m], y [m], ψ [rad])`` in the ISO world frame, now."""
        st = self._state0
        return float(st[K.K_VEH + S_X]), float(st[K.K_VEH + S_Y]), float(st[K.K_VEH + S_PSI])

    @property
    def lateral_speed_mps(self) -> float:
        """Lateral speed at the centre of gravity, ISO (left +) [m/s]."""
        return float(self._state0[K.K_VEH + S_VY])

    @property
    def yaw_rate_rad_s(self) -> float:
        """Yaw rate now, ISO (counter-clockwise +) [rad/s]."""
        return float(self._state0[K.K_VEH + 4])

    @property
    def road_wheel_angle_rad(self) -> float:
        """Front road-wheel angle now (rack angle over the steering ratio) [rad]."""
        return float(self._state0[K.K_RACK] / self.config.vehicle.steering_ratio)

    @property
    def cg_to_front_m(self) -> float:
        """Distance from the centre of gravity to the front axle [m]."""
        return float(self.config.vehicle.cg_to_front_m)

    def observation(
        self,
        *,
        speed_mps: float,
        offset_m: float,
        heading_error_rad: float,
        curvatures_1pm: tuple[float, float, float],
    ) -> np.ndarray:
        """The shared observation vector (:mod:`envs.observation`).

        Parameters
        ----------
        speed_mps
            Speed now [m/s].
        offset_m, heading_error_rad
            Lateral offset and heading error to the lane centre, left + [m, rad].
        curvatures_1pm
            Path curvature at the car, 1 s and 2 s ahead, left + [1/m].
        """
        c0, c1, c2 = curvatures_1pm
        obs = np.empty(N_OBS, dtype=np.float32)  # a new array per call: callers keep them
        observation_vector(
            self.last, speed_mps, offset_m, heading_error_rad, c0, c1, c2, OBS_LOW64,
            OBS_HIGH64, obs,
        )  # fmt: skip
        return obs

    def info(self) -> dict[str, Any]:
        """The SBW entries of every environment's ``info``."""
        o = self.last.tolist()
        return {
            "time_s": self.steps * self.dt_s,
            "true_stiffness_ratio": self.truth.value(),
            "estimated_stiffness_ratio": o[K.O_EST_K],
            "rho_d": o[K.O_RHO_D],
            "rho_f": o[K.O_RHO_F],
            "rho_k": o[K.O_RHO_K],
            "gamma": o[K.O_GAMMA],
            "margin_5_33a": o[K.O_M33A],
            "margin_5_35": o[K.O_M35],
            "driver_torque_nm": o[K.O_TSW],
            "hand_wheel_angle_rad": o[K.O_THETA],
            "diverged": bool(self._state0[K.K_DIVERGED] >= 0),
        }


END_REASONS = (
    "duration", "route_end", "left_road", "collided", "diverged", "error", "timeout",
)  # fmt: skip
"""Why an episode ended (``info["end_reason"]`` on its last step, the episode table).

``duration``: the requested ``duration_s`` was reached; ``route_end``: the
route (road, plan or SUMO route) ended first; ``left_road``: the car left the
road; ``collided``: it hit another vehicle; ``diverged``: the hand wheel
diverged; ``error``: the run failed; ``timeout``: the run took longer than its
wall-time limit ``max_wall_s`` (these two are set by the batch, never by an env)."""


def end_reason(
    *, diverged: bool, collided: bool, left_road: bool, route_end: bool, time_up: bool
) -> str | None:
    """The :data:`END_REASONS` entry of a step, ``None`` while the episode goes on.

    When several hold on the same step the first of ``diverged``,
    ``collided``, ``left_road``, ``route_end``, ``duration`` is reported: a
    failure outranks a limit, and the more basic failure the one it causes.
    """
    for flag, name in (
        (diverged, "diverged"),
        (collided, "collided"),
        (left_road, "left_road"),
        (route_end, "route_end"),
        (time_up, "duration"),
    ):
        if flag:
            return name
    return None


def wrap_angle(angle_rad: float) -> float:
    """Angle wrapped into [-π, π) [rad]."""
    return float((angle_rad + np.pi) % (2 * np.pi) - np.pi)


def lane_keeping_reward(offset_m: float, half_width_m: float, failed: bool = False) -> float:
    """``1 − (offset / half lane)²`` clipped to [0, 1]; 0 once off the road or collided."""
    if failed:
        return 0.0
    return float(1.0 - min(1.0, (offset_m / half_width_m) ** 2))


class EgoEnvMixin:
    """The SBW car's figures on an environment that holds one in ``self.ego``."""

    ego: SbwEgo

    @property
    def config(self) -> SbwConfig:
        """The SBW vehicle and controller in use (hand damping included)."""
        return self.ego.config

    @property
    def samples_per_step(self) -> int:
        """1 kHz samples per driver decision."""
        return self.ego.samples_per_step

    @property
    def dt_s(self) -> float:
        """Time between driver decisions [s]."""
        return self.ego.dt_s

    @property
    def max_torque_nm(self) -> float:
        """Driver torque of action +1 [N·m]."""
        return self.ego.max_torque_nm
